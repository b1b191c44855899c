"""End-to-end cost of the grasp service over Zenoh, against a bare Zenoh echo, in one run.

Starts ``python -m service`` (default settings: 2 workers, queue depth 16, INFO logging to a
temp file) as a peer on a free loopback port, publishes the 640x480 mono8 ``u_shape`` demo
scene with ``CameraPublisher`` and measures, from a ``GraspClient`` (client mode):

1. plan round trips on the published frame (``client.plan("cam0")``), with the service's own
   ``timing_ms["plan"]``: target p50 round trip < p50 plan time + 2 ms;
2. the same with the query carrying the scene as a PNG file (``image=path``);
3. a bare Zenoh echo queryable (a separate peer process) answering queries of the same sizes
   (the 71-byte request JSON; the request JSON plus the PNG as attachment), echoed back;
4. throughput with 1, 4 and 16 concurrent clients (threads, one ``GraspClient`` each), counting
   replies ok / error / lost (timeout) / mismatched request ids: target none lost, none
   mismatched;
5. one client asking one query at a time of this service and of a second one with planner
   processes (``--processes 2``), in turns of 25 queries: what the processes cost in latency
   when they are idle between queries.

Only loopback addresses and free ports are used; multicast scouting is off everywhere.

    .venv/bin/python bench/service.py [--requests N] [--warmup N]
        [--throughput-requests M] [--concurrency 1,4,16] [--out bench/results/service.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path, and its name would shadow the
# `service` package it benchmarks: put the repository root there instead (for bench._common).
if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

import argparse
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import zenoh
from quadgrasp_client import (
    CameraPublisher,
    GraspClient,
    PlanReply,
    UnknownCamera,
)
from quadgrasp_client.protocol import FrameInfo, PlanRequest, parse_reply
from quadgrasp_client.session import open_session

from bench._common import Tally, ask, machine, median_ms, pct, summary
from planner_core.scenes import demo_scene
from service.process import ServiceProcess, free_port, start_service

CELL = "cell0"
CAMERA = "cam0"
SERVICE_ID = "svc-bench"
ECHO_KEY = "bench/echo"
TARGET_OVERHEAD_MS = 2.0
QUERY_TIMEOUT_S = 10.0

ECHO_SCRIPT = r"""
import sys, threading
import zenoh
from quadgrasp_client.session import open_session

session = open_session(mode="peer", connect=[], listen=[sys.argv[1]])
queryable = session.declare_queryable(sys.argv[2], zenoh.handlers.FifoChannel(256))

def serve():
    try:
        for query in queryable.handler:  # ends when the queryable is undeclared
            with query:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                att = query.attachment.to_bytes() if query.attachment is not None else None
                query.reply(query.key_expr, payload, attachment=att)
    except Exception as exc:
        print(f"echo: serve loop ended: {exc!r}", file=sys.stderr, flush=True)

server = threading.Thread(target=serve)
server.start()
print("ready", flush=True)
try:
    sys.stdin.read()  # until the parent closes our stdin
except KeyboardInterrupt:
    pass
finally:
    queryable.undeclare()
    server.join(timeout=5)
    session.close()
    print(f"echo: stopped, serve loop alive={server.is_alive()}", file=sys.stderr, flush=True)
"""


# -- processes ---------------------------------------------------------------------------------


@dataclass
class Proc:
    """The echo child process, how to reach it, and where it logs."""

    proc: subprocess.Popen[bytes]
    endpoint: str
    log_path: Path

    def log_tail(self, n: int = 30) -> str:
        """The last lines it logged."""
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


def start_echo(tmp: Path) -> Proc:
    """The echo peer process; returns once it has declared its queryable."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log_path = tmp / "echo.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-c", ECHO_SCRIPT, endpoint, ECHO_KEY],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=log,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    echo = Proc(proc, endpoint, log_path)
    assert proc.stdout is not None
    line = proc.stdout.readline()  # blocks until "ready" or EOF when the process dies
    if line.strip() != b"ready":
        stop_echo(echo)
        raise RuntimeError(f"echo process failed ({line!r}):\n{echo.log_tail()}")
    return echo


def stop_echo(echo: Proc, timeout_s: float = 10.0) -> int:
    """Close its stdin (it then leaves cleanly); SIGINT, then kill, if it does not."""
    with suppress(OSError):
        if echo.proc.stdin is not None:
            echo.proc.stdin.close()
    for action in (None, signal.SIGINT):
        if action is not None and echo.proc.poll() is None:
            echo.proc.send_signal(action)
        try:
            return echo.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            continue
    echo.proc.kill()
    return echo.proc.wait()


@contextmanager
def processes(tmp: Path) -> Iterator[tuple[ServiceProcess, Proc, dict[str, Any]]]:
    """The service and the echo process, both stopped at the end whatever happens."""
    exits: dict[str, Any] = {"service": None, "echo": None}
    svc = start_service(service_id=SERVICE_ID, cell=CELL, log_path=tmp / "service.log")
    try:
        echo = start_echo(tmp)
        try:
            yield svc, echo, exits
        finally:
            exits["echo"] = stop_echo(echo)
            if exits["echo"] != 0:
                exits["echo_log_tail"] = echo.log_tail()
    finally:
        exits["service"] = svc.stop()
        if exits["service"] != 0:
            exits["service_log_tail"] = "\n".join(svc.log().splitlines()[-30:])


# -- measurements ------------------------------------------------------------------------------


def publish_frame(endpoint: str, image: np.ndarray, client: GraspClient) -> FrameInfo:
    """Publish the scene on ``cam0`` until the service has it (a plan succeeds)."""
    with CameraPublisher(CAMERA, cell=CELL, connect=[endpoint]) as cam:
        deadline = time.monotonic() + 30
        while True:
            info = cam.publish(image)
            try:
                client.plan(CAMERA, timeout_s=5.0)
                return info
            except UnknownCamera:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)


def plan_latency(client: GraspClient, n: int, warmup: int, image: Path | None) -> dict[str, Any]:
    """Round trips of ``client.plan`` and the service's timing figures."""
    rtt: list[float] = []
    timing: dict[str, list[float]] = {}
    statuses: dict[str, int] = {}
    reply_bytes = 0
    ids: list[str] = []
    for i in range(warmup + n):
        t0 = time.perf_counter()
        reply = client.plan(CAMERA, image=image)
        dt = (time.perf_counter() - t0) * 1e3
        if i < warmup:
            continue
        rtt.append(dt)
        ids.append(str(reply.request_id))
        statuses[reply.status] = statuses.get(reply.status, 0) + 1
        for k, v in reply.timing_ms.items():
            timing.setdefault(k, []).append(v)
        reply_bytes = len(json.dumps(reply.raw).encode())
    rt = summary(rtt)
    plan_p50 = pct(timing.get("plan", []), 50)
    return {
        "round_trip": rt,
        "service_timing_ms_median": {k: statistics.median(v) for k, v in sorted(timing.items())},
        "plan_p50_ms": plan_p50,
        "overhead_p50_ms": rt["p50_ms"] - plan_p50,
        "statuses": statuses,
        "reply_json_bytes": reply_bytes,
        "request_ids": ids,  # replaced by the service-side dwell figures once the log is read
    }


def add_dwell(case: dict[str, Any], dwell_by_id: dict[str, float]) -> None:
    """Replace a case's request ids by the service's own received-to-replied times.

    The service logs ``ms=`` per plan: from the dispatcher taking the query off the channel to
    after the reply and the result publication, so it slightly overstates the part before the
    reply leaves.
    """
    ids = case.pop("request_ids")
    dwell = [dwell_by_id[i] for i in ids if i in dwell_by_id]
    dwell_p50 = pct(dwell, 50)
    case["service_dwell"] = summary(dwell)
    case["outside_service_p50_ms"] = case["round_trip"]["p50_ms"] - dwell_p50
    timing = case["service_timing_ms_median"]
    case["service_non_plan_p50_ms"] = dwell_p50 - sum(
        timing.get(k, 0.0) for k in ("decode", "plan", "encode")
    )


def read_dwell(log_path: Path) -> dict[str, float]:
    """request_id -> ``ms`` of every ``plan ok`` line of the service log."""
    out: dict[str, float] = {}
    for line in log_path.read_text(errors="replace").splitlines():
        if " plan ok " not in line:
            continue
        fields = dict(f.split("=", 1) for f in line.split() if "=" in f)
        with suppress(KeyError, ValueError):
            out[fields["request_id"]] = float(fields["ms"])
    return out


def echo_latency(
    session: zenoh.Session, payload: bytes, attachment: bytes | None, n: int, warmup: int
) -> dict[str, Any]:
    """Round trips of a bare query to the echo queryable; the reply is read like a plan's."""
    rtt: list[float] = []
    for i in range(warmup + n):
        t0 = time.perf_counter()
        got = None
        for reply in session.get(
            ECHO_KEY, payload=payload, attachment=attachment, timeout=QUERY_TIMEOUT_S
        ):
            if reply.ok is None:
                raise RuntimeError("echo replied with an error")
            got = reply.ok.payload.to_bytes()
            if reply.ok.attachment is not None:
                reply.ok.attachment.to_bytes()
            break
        dt = (time.perf_counter() - t0) * 1e3
        if got is None:
            raise RuntimeError("echo query got no reply")
        if got != payload:
            raise RuntimeError("echo replied with other bytes")
        if i >= warmup:
            rtt.append(dt)
    return {
        "payload_bytes": len(payload),
        "attachment_bytes": 0 if attachment is None else len(attachment),
        "round_trip": summary(rtt),
    }


def wait_for_echo(session: zenoh.Session, timeout_s: float = 30.0) -> None:
    """Query the echo until it answers (its queryable may take a moment to be routed)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for reply in session.get(ECHO_KEY, payload=b"ping", timeout=1.0):
            if reply.ok is not None:
                return
        time.sleep(0.05)
    raise RuntimeError("echo queryable never answered")


def client_thread(endpoint: str, m: int, barrier: threading.Barrier, out: Tally) -> None:
    """One concurrent client: its own GraspClient, ``m`` plans on the published frame (a busy
    reply is not retried here: it counts as an error with code ``busy``)."""
    with GraspClient(CELL, connect=[endpoint], timeout_s=QUERY_TIMEOUT_S) as client:
        client.wait_for_service()
        barrier.wait()
        for _ in range(m):
            t0 = time.perf_counter()
            reply = ask(out, lambda: client.plan(CAMERA), retry_busy=False)
            if reply is not None:
                out.answered(reply, (time.perf_counter() - t0) * 1e3)


def throughput(endpoint: str, clients: int, m: int) -> dict[str, Any]:
    """``clients`` threads doing ``m`` plans each, started together."""
    tallies = [Tally() for _ in range(clients)]
    barrier = threading.Barrier(clients + 1)
    crashed: list[str] = []

    def run(t: Tally) -> None:
        try:
            client_thread(endpoint, m, barrier, t)
        except BaseException as exc:  # report it rather than hang the barrier
            crashed.append(f"{type(exc).__name__}: {exc}")
            barrier.abort()

    threads = [
        threading.Thread(target=run, args=(t,), name=f"client-{i}") for i, t in enumerate(tallies)
    ]
    for t in threads:
        t.start()
    try:
        barrier.wait(timeout=60)
    except threading.BrokenBarrierError:
        for t in threads:
            t.join()
        raise RuntimeError(f"client threads did not start: {crashed}") from None
    t0 = time.perf_counter()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    if crashed:
        raise RuntimeError(f"client threads failed: {crashed}")
    every = Tally.combined(tallies)
    return {
        "clients": clients,
        "requests_per_client": m,
        "requests": clients * m,
        "wall_s": wall,
        "plans_per_s": every.ok / wall,
        "latency_ok": summary(every.latencies_ms),
        "ok": every.ok,
        "error": every.error,
        "lost": every.lost,
        "mismatched": every.mismatched,
        "other": every.other,
        "errors_by_code": every.errors_by_code,
        "samples": every.samples[:5],
    }


def pool_latency(
    endpoint: str, tmp: Path, image: np.ndarray, n: int, warmup: int, *, turn: int = 25
) -> dict[str, Any]:
    """Case 5: round trips of one client to this service (planning threads) and to one with
    planner processes, taking turns of ``turn`` queries, and the two services' plan times."""
    pool = start_service(
        "--processes", "2", service_id=f"{SERVICE_ID}-p", cell=CELL, log_path=tmp / "pool.log"
    )
    rtt: dict[str, list[float]] = {"threads": [], "processes": []}
    plan: dict[str, list[float]] = {"threads": [], "processes": []}
    try:
        with (
            GraspClient(CELL, connect=[endpoint], timeout_s=QUERY_TIMEOUT_S) as threads,
            GraspClient(CELL, connect=[pool.endpoint], timeout_s=QUERY_TIMEOUT_S) as procs,
        ):
            procs.wait_for_service()
            publish_frame(pool.endpoint, image, procs)
            clients = {"threads": threads, "processes": procs}
            for client in clients.values():
                for _ in range(warmup):
                    client.plan(CAMERA)
            while len(rtt["threads"]) < n:
                for name, client in clients.items():
                    for _ in range(min(turn, n - len(rtt[name]))):
                        t0 = time.perf_counter()
                        reply = client.plan(CAMERA)
                        rtt[name].append((time.perf_counter() - t0) * 1e3)
                        plan[name].append(reply.timing_ms["plan"])
    finally:
        exit_code = pool.stop()
    out: dict[str, Any] = {
        name: {"round_trip": summary(rtt[name]), "plan_p50_ms": pct(plan[name], 50)} for name in rtt
    }
    out["extra_round_trip_p50_ms"] = (
        out["processes"]["round_trip"]["p50_ms"] - out["threads"]["round_trip"]["p50_ms"]
    )
    out["extra_plan_p50_ms"] = out["processes"]["plan_p50_ms"] - out["threads"]["plan_p50_ms"]
    out["turn"] = turn
    out["service_exit"] = exit_code
    return out


def local_costs(reply_json: bytes, repeats: int = 200) -> dict[str, float]:
    """What a reply's JSON costs in-process: serialising (service) and parsing (client)."""
    obj = json.loads(reply_json)
    return {
        "json_dumps_ms": median_ms(lambda: json.dumps(obj).encode(), repeats, warm_up=False),
        "client_parse_ms": median_ms(
            lambda: PlanReply.from_dict(parse_reply(reply_json)), repeats, warm_up=False
        ),
    }


# -- report ------------------------------------------------------------------------------------


def fmt(x: float) -> str:
    """A millisecond figure."""
    return f"{x:8.3f}"


def print_report(res: dict[str, Any]) -> None:
    """The readable table."""
    c1, c2 = res["cases"]["published_frame"], res["cases"]["query_png"]
    e1, e2 = res["cases"]["echo_request"], res["cases"]["echo_png"]
    p = res["parameters"]
    print(
        f"\nquadgrasp service bench: 640x480 mono8 u_shape, {p['requests']} requests after "
        f"{p['warmup']} warm-up, service workers={p['service_workers']}, "
        f"{res['machine']['cpus']} CPUs, zenoh {res['machine']['eclipse_zenoh']}\n"
    )
    print(
        f"{'case':34s} {'bytes out':>10s} {'p50 ms':>8s} {'p99 ms':>8s} {'mean ms':>8s} "
        f"{'plan p50':>8s} {'rt-plan':>8s}"
    )
    for name, c, nbytes in (
        ("1 plan, published frame", c1, p["request_bytes"]),
        ("2 plan, query carries PNG", c2, p["request_png_bytes"] + p["png_bytes"]),
    ):
        rt = c["round_trip"]
        print(
            f"{name:34s} {nbytes:10d} {fmt(rt['p50_ms'])} {fmt(rt['p99_ms'])} "
            f"{fmt(rt['mean_ms'])} {fmt(c['plan_p50_ms'])} {fmt(c['overhead_p50_ms'])}"
        )
    for name, e in (("3a echo, request-size payload", e1), ("3b echo, request + PNG attach.", e2)):
        rt = e["round_trip"]
        nbytes = e["payload_bytes"] + e["attachment_bytes"]
        print(
            f"{name:34s} {nbytes:10d} {fmt(rt['p50_ms'])} {fmt(rt['p99_ms'])} "
            f"{fmt(rt['mean_ms'])} {'':>8s} {'':>8s}"
        )
    print(
        "\nservice timing_ms medians (case 1): "
        + ", ".join(f"{k}={v:.3f}" for k, v in c1["service_timing_ms_median"].items())
    )
    print(
        "service timing_ms medians (case 2): "
        + ", ".join(f"{k}={v:.3f}" for k, v in c2["service_timing_ms_median"].items())
    )
    b = res["overhead_breakdown_case1"]
    print(
        f"case 1 overhead {b['overhead_p50_ms']:.3f} ms = echo p50 {b['echo_p50_ms']:.3f} + "
        f"service decode+encode {b['service_decode_encode_ms']:.3f} + reply json.dumps "
        f"~{b['json_dumps_ms']:.3f} + client parse ~{b['client_parse_ms']:.3f} + rest "
        f"{b['unexplained_ms']:.3f} (reply {c1['reply_json_bytes']} B JSON)"
    )
    for name, c in (("case 1", c1), ("case 2", c2)):
        print(
            f"{name}: service dwell (log ms=, received->replied) p50 "
            f"{c['service_dwell']['p50_ms']:.3f} ms, of which not decode/plan/encode "
            f"{c['service_non_plan_p50_ms']:.3f}; round trip outside the service p50 "
            f"{c['outside_service_p50_ms']:.3f} ms"
        )
    print(
        f"\n{'clients':>7s} {'req/client':>10s} {'plans/s':>8s} {'p50 ms':>8s} {'p99 ms':>8s} "
        f"{'ok':>6s} {'error':>6s} {'lost':>5s} {'mism.':>5s} {'other':>5s}"
    )
    for t in res["cases"]["throughput"]:
        lat = t["latency_ok"]
        print(
            f"{t['clients']:7d} {t['requests_per_client']:10d} {t['plans_per_s']:8.1f} "
            f"{fmt(lat['p50_ms'])} {fmt(lat['p99_ms'])} {t['ok']:6d} {t['error']:6d} "
            f"{t['lost']:5d} {t['mismatched']:5d} {t['other']:5d}"
            + (f"  {t['errors_by_code']}" if t["errors_by_code"] else "")
        )
    q = res["cases"]["one_client_threads_vs_processes"]
    print(
        f"\none client, one query at a time, in turns of {q['turn']}: round trip p50 "
        f"{q['threads']['round_trip']['p50_ms']:.2f} ms (planning threads) against "
        f"{q['processes']['round_trip']['p50_ms']:.2f} ms (--processes 2): "
        f"{q['extra_round_trip_p50_ms']:+.2f} ms, of which plan "
        f"{q['extra_plan_p50_ms']:+.2f} ms ({q['threads']['plan_p50_ms']:.2f} against "
        f"{q['processes']['plan_p50_ms']:.2f})"
    )
    print()
    for k, v in res["targets"].items():
        print(f"target {k}: {v['description']}: {'met' if v['met'] else 'MISSED'}")
    print(
        f"\nrun time {res['run_time_s']:.1f} s; service exit {res['exit_codes']['service']}, "
        f"echo exit {res['exit_codes']['echo']}"
    )
    for name in ("service", "echo"):
        tail = res["exit_codes"].get(f"{name}_log_tail")
        if tail:
            print(f"{name} log tail:\n{tail}")


# -- main --------------------------------------------------------------------------------------


def run(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """Every measurement, with both processes up."""
    t_start = time.perf_counter()
    image = np.ascontiguousarray(demo_scene("u_shape").image)
    if image.shape != (480, 640) or image.dtype != np.uint8:
        raise RuntimeError(f"expected a 480x640 uint8 scene, got {image.shape} {image.dtype}")
    png = tmp / "u_shape.png"
    if not cv2.imwrite(str(png), image):
        raise RuntimeError(f"cv2.imwrite failed for {png}")
    png_bytes = png.read_bytes()
    req = PlanRequest(camera=CAMERA, request_id=uuid.uuid4().hex).to_json()
    req_png = PlanRequest(
        camera=CAMERA,
        request_id=uuid.uuid4().hex,
        image=FrameInfo(encoding="png", frame_id=0, stamp_ns=time.time_ns()),
    ).to_json()
    levels = [int(c) for c in args.concurrency.split(",")]
    per_client = {c: max(5, round(args.throughput_requests / math.sqrt(c))) for c in levels}

    with processes(tmp) as (svc, echo, exits):
        with GraspClient(CELL, connect=[svc.endpoint], timeout_s=QUERY_TIMEOUT_S) as client:
            client.wait_for_service()
            frame = publish_frame(svc.endpoint, image, client)
            case1 = plan_latency(client, args.requests, args.warmup, None)
            case2 = plan_latency(client, args.requests, args.warmup, png)
        echo_session = open_session(mode="client", connect=[echo.endpoint])
        try:
            wait_for_echo(echo_session)
            echo1 = echo_latency(echo_session, req, None, args.requests, args.warmup)
            echo2 = echo_latency(echo_session, req_png, png_bytes, args.requests, args.warmup)
        finally:
            echo_session.close()
        tput = [throughput(svc.endpoint, c, per_client[c]) for c in levels]
        pooled = pool_latency(svc.endpoint, tmp, image, args.requests, args.warmup)
        with GraspClient(CELL, connect=[svc.endpoint], timeout_s=QUERY_TIMEOUT_S) as client:
            health = client.health(SERVICE_ID)
            reply_json = json.dumps(client.plan(CAMERA).raw).encode()
    costs = local_costs(reply_json)
    assert svc.log_path is not None
    dwell_by_id = read_dwell(svc.log_path)
    add_dwell(case1, dwell_by_id)
    add_dwell(case2, dwell_by_id)
    run_time = time.perf_counter() - t_start

    timing1 = case1["service_timing_ms_median"]
    decode_encode = timing1.get("decode", 0.0) + timing1.get("encode", 0.0)
    echo_p50 = echo1["round_trip"]["p50_ms"]
    breakdown = {
        "overhead_p50_ms": case1["overhead_p50_ms"],
        "echo_p50_ms": echo_p50,
        "service_decode_encode_ms": decode_encode,
        "json_dumps_ms": costs["json_dumps_ms"],
        "client_parse_ms": costs["client_parse_ms"],
        "service_dwell_p50_ms": case1["service_dwell"]["p50_ms"],
        "service_non_plan_p50_ms": case1["service_non_plan_p50_ms"],
        "outside_service_p50_ms": case1["outside_service_p50_ms"],
        "unexplained_ms": case1["overhead_p50_ms"]
        - echo_p50
        - decode_encode
        - costs["json_dumps_ms"]
        - costs["client_parse_ms"],
    }
    overhead_met = case1["round_trip"]["p50_ms"] < case1["plan_p50_ms"] + TARGET_OVERHEAD_MS
    targets = {
        "case1_overhead": {
            "description": f"case 1 p50 round trip < p50 plan time + {TARGET_OVERHEAD_MS:g} ms "
            f"({case1['round_trip']['p50_ms']:.3f} vs "
            f"{case1['plan_p50_ms'] + TARGET_OVERHEAD_MS:.3f})",
            "met": bool(overhead_met),
        },
        "no_lost": {
            "description": f"zero lost replies at every concurrency ({[t['lost'] for t in tput]})",
            "met": all(t["lost"] == 0 for t in tput),
        },
        "no_mismatched": {
            "description": "zero mismatched replies at every concurrency "
            f"({[t['mismatched'] for t in tput]})",
            "met": all(t["mismatched"] == 0 for t in tput),
        },
    }
    return {
        "machine": machine(),
        "parameters": {
            "requests": args.requests,
            "warmup": args.warmup,
            "throughput_requests": args.throughput_requests,
            "concurrency": levels,
            "requests_per_client": {str(c): m for c, m in per_client.items()},
            "scene": "u_shape",
            "image_hw": list(image.shape),
            "encoding": "mono8",
            "published_frame_id": frame.frame_id,
            "png_bytes": len(png_bytes),
            "request_bytes": len(req),
            "request_png_bytes": len(req_png),
            "service_workers": health.get("config", {}).get("workers"),
            "service_queue_depth": health.get("config", {}).get("queue_depth"),
            "service_log_level": "INFO",
            "client_mode": "client",
            "service_mode": health.get("config", {}).get("zenoh", {}).get("mode"),
            "query_timeout_s": QUERY_TIMEOUT_S,
        },
        "cases": {
            "published_frame": case1,
            "query_png": case2,
            "echo_request": echo1,
            "echo_png": echo2,
            "throughput": tput,
            "one_client_threads_vs_processes": pooled,
        },
        "overhead_breakdown_case1": breakdown,
        "service_health_after_throughput": {k: v for k, v in health.items() if k != "config"},
        "targets": targets,
        "targets_met": all(t["met"] for t in targets.values()),
        "exit_codes": exits,
        "run_time_s": run_time,
    }


def main() -> int:
    """Run, print the table, write the JSON; exit 1 if a target is missed."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--requests", type=int, default=300, help="timed requests per latency case")
    p.add_argument("--warmup", type=int, default=20, help="untimed requests before each case")
    p.add_argument(
        "--throughput-requests",
        type=int,
        default=100,
        help="requests of the single client; c clients do this / sqrt(c) each",
    )
    p.add_argument("--concurrency", default="1,4,16", help="comma-separated client counts")
    p.add_argument("--out", type=Path, default=Path("bench/results/service.json"))
    args = p.parse_args()
    if args.requests < 1 or args.warmup < 0 or args.throughput_requests < 1:
        p.error("--requests and --throughput-requests must be >= 1, --warmup >= 0")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="quadgrasp-bench-") as d:
        tmp = Path(d)
        try:
            res = run(args, tmp)
        except BaseException:
            log = tmp / "service.log"
            if log.exists():
                tail = log.read_text(errors="replace").splitlines()[-20:]
                print("service log tail:\n" + "\n".join(tail), file=sys.stderr)
            raise
    res["run_time_s"] = time.perf_counter() - t0
    print_report(res)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0 if res["targets_met"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
