"""Throughput with one and with two service replicas behind a router, in one run.

Starts a Zenoh router (``service.process.start_router``: a Python session in router mode on
a free loopback port, multicast scouting off) and two replicas ``svc-r1`` and ``svc-r2``
(``--workers 1 --processes 0`` each, client mode, connected to the router), publishes the
640x480 mono8 ``u_shape`` demo scene on ``cam0`` through the router, and measures N client
threads (one ``GraspClient`` each, connected to the router) doing M plans each on that frame,
in rounds that alternate between

- one replica: every query pinned to ``svc-r1`` (``svc-r2`` stays up but idle), and
- two replicas: the clients spread their queries over both (least outstanding first).

Alternating rounds, rather than one long phase each, keep a noisy machine from favouring one
side. Prints every round, the medians and their ratio; writes
``bench/results/replicas.json``. Counts replies ok / error / busy (retried after a back-off) /
lost / mismatched (a reply to another request, or for another frame).

    .venv/bin/python bench/replicas.py [--clients 8] [--requests 150] [--rounds 3]
        [--warmup 10] [--service-args "--workers 1 --processes 0"]
        [--out bench/results/replicas.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path, and bench/service.py would
# shadow the `service` package: put the repository root there instead.
if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

import argparse
import json
import os
import statistics
import tempfile
import threading
import time
from typing import Any

import numpy as np
from quadgrasp_client import (
    CameraPublisher,
    GraspClient,
    GraspTimeout,
    ServiceError,
    UnknownCamera,
)

from bench._common import Tally, ask, cpu_s, load_average, machine, summary, tree_cpu_s
from planner_core.scenes import demo_scene
from service.process import RouterProcess, ServiceProcess, start_router, start_service

CELL = "cell0"
CAMERA = "cam0"
QUERY_TIMEOUT_S = 10.0


def one_query(client: GraspClient, frame_id: int, pin: str | None, t: Tally) -> None:
    """One plan on the published frame (busy retried after a back-off), checked, counted;
    asked of replica ``pin`` if given."""
    t0 = time.perf_counter()
    reply = ask(
        t,
        lambda: client.plan(CAMERA, frame_id=frame_id, timeout_s=QUERY_TIMEOUT_S, service_id=pin),
    )
    if reply is None:
        return
    if reply.frame_id != frame_id or reply.camera != CAMERA:
        t.mismatch("frame_id", f"asked frame {frame_id}, got {reply.frame_id}")
        return
    t.answered(reply, (time.perf_counter() - t0) * 1e3)


def measure(
    router: RouterProcess,
    services: list[ServiceProcess],
    frame_id: int,
    clients: int,
    requests: int,
    warmup: int,
    pin: str | None,
) -> dict[str, Any]:
    """``clients`` threads doing ``warmup`` then ``requests`` plans each (all asked of ``pin``
    if given), timed together."""
    want = {s.service_id for s in services}
    tallies = [Tally() for _ in range(clients)]
    ready = threading.Barrier(clients + 1)
    crashed: list[str] = []

    def run(t: Tally) -> None:
        try:
            with GraspClient(CELL, connect=[router.endpoint], timeout_s=QUERY_TIMEOUT_S) as client:
                deadline = time.monotonic() + 30
                while set(client.services()) != want:
                    if time.monotonic() > deadline:
                        raise RuntimeError(f"saw {client.services()}, not {sorted(want)}")
                    time.sleep(0.02)
                scratch = Tally()
                for _ in range(warmup):
                    one_query(client, frame_id, pin, scratch)
                ready.wait()
                for _ in range(requests):
                    one_query(client, frame_id, pin, t)
        except BaseException as exc:  # report it rather than hang the barrier
            crashed.append(f"{type(exc).__name__}: {exc}")
            ready.abort()

    threads = [
        threading.Thread(target=run, args=(t,), name=f"client-{i}") for i, t in enumerate(tallies)
    ]
    for th in threads:
        th.start()
    try:
        ready.wait(timeout=120)
    except threading.BrokenBarrierError:
        for th in threads:
            th.join()
        raise RuntimeError(f"client threads failed: {crashed}") from None
    pids = [router.proc.pid] + [s.proc.pid for s in services]
    cpu0 = {pid: sum(tree_cpu_s(pid).values()) for pid in pids}
    own0 = cpu_s(os.getpid()) or 0.0
    load = load_average()
    t0 = time.perf_counter()
    for th in threads:
        th.join()
    wall = time.perf_counter() - t0
    cpu = {pid: sum(tree_cpu_s(pid).values()) - cpu0[pid] for pid in pids}
    own = (cpu_s(os.getpid()) or 0.0) - own0
    if crashed:
        raise RuntimeError(f"client threads failed: {crashed}")
    every = Tally.combined(tallies)
    return {
        "replicas": 1 if pin is not None else len(services),
        "clients": clients,
        "requests_per_client": requests,
        "warmup_per_client": warmup,
        "wall_s": wall,
        "plans_per_s": every.ok / wall,
        "latency_ok_ms": summary(every.latencies_ms),
        **every.counts(),
        "by_service": dict(sorted(every.by_service.items())),
        "samples": every.samples[:5],
        "cpu_s_per_s": {
            "router": cpu[router.proc.pid] / wall,
            **{s.service_id: cpu[s.proc.pid] / wall for s in services},
            "bench_process": own / wall,
        },
        "load_average_before": load,
        "load_average_after": load_average(),
    }


def publish(router: RouterProcess, services: list[ServiceProcess], image: np.ndarray) -> int:
    """Publish the scene until every replica has it (a plan pinned to each succeeds); its id."""
    with (
        CameraPublisher(CAMERA, cell=CELL, connect=[router.endpoint]) as cam,
        GraspClient(CELL, connect=[router.endpoint], timeout_s=QUERY_TIMEOUT_S) as client,
    ):
        deadline = time.monotonic() + 30
        info = cam.publish(image)
        pending = {s.service_id for s in services}
        while pending:
            for sid in sorted(pending):
                try:
                    client.plan(CAMERA, frame_id=info.frame_id, service_id=sid)
                    pending.discard(sid)
                except (UnknownCamera, ServiceError, GraspTimeout):
                    if time.monotonic() > deadline:
                        raise
            time.sleep(0.05)
        return info.frame_id


def run(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """The rounds, with the router and both replicas up."""
    image = np.ascontiguousarray(demo_scene("u_shape").image)
    service_args = args.service_args.split()
    router = start_router()
    services: list[ServiceProcess] = []
    exits: dict[str, int | None] = {}
    rounds: list[dict[str, Any]] = []
    try:
        for sid in ("svc-r1", "svc-r2"):
            services.append(
                start_service(
                    *service_args,
                    service_id=sid,
                    cell=CELL,
                    router=router.endpoint,
                    log_path=tmp / f"{sid}.log",
                )
            )
        frame_id = publish(router, services, image)
        for _ in range(args.rounds):
            m = (router, services, frame_id, args.clients, args.requests, args.warmup)
            rounds.append({"one_replica": measure(*m, "svc-r1"), "two_replicas": measure(*m, None)})
    finally:
        for s in services:
            exits[s.service_id] = s.stop()
        exits["router"] = router.stop()
    one = statistics.median(r["one_replica"]["plans_per_s"] for r in rounds)
    two = statistics.median(r["two_replicas"]["plans_per_s"] for r in rounds)
    per_round = [r["two_replicas"]["plans_per_s"] / r["one_replica"]["plans_per_s"] for r in rounds]
    return {
        "machine": machine(),
        "parameters": {
            "clients": args.clients,
            "requests_per_client": args.requests,
            "rounds": args.rounds,
            "warmup_per_client": args.warmup,
            "service_args": service_args,
            "scene": "u_shape",
            "image_hw": list(image.shape),
            "encoding": "mono8",
            "query_timeout_s": QUERY_TIMEOUT_S,
            "router": "python zenoh session in router mode (service.process.start_router)",
        },
        "rounds": rounds,
        "one_replica_plans_per_s_median": one,
        "two_replicas_plans_per_s_median": two,
        # Each round's two-replica figure over its own one-replica figure (paired: drift in
        # the machine's load between rounds cancels out), and the median of those.
        "ratio_per_round": per_round,
        "ratio": statistics.median(per_round),
        "ratio_of_medians": two / one,
        "exit_codes": exits,
    }


def main() -> int:
    """Run, print, write the JSON; exit 1 if a reply was lost or mismatched."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--clients", type=int, default=8, help="concurrent clients (threads)")
    p.add_argument("--requests", type=int, default=150, help="queries per client per phase")
    p.add_argument("--rounds", type=int, default=3, help="rounds of one, then two replicas")
    p.add_argument("--warmup", type=int, default=10, help="untimed queries per client per phase")
    p.add_argument(
        "--service-args", default="--workers 1 --processes 0", help="options of each replica"
    )
    p.add_argument("--out", type=Path, default=Path("bench/results/replicas.json"))
    args = p.parse_args()
    if min(args.clients, args.requests, args.rounds) < 1 or args.warmup < 0:
        p.error("--clients, --requests and --rounds must be >= 1, --warmup >= 0")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="quadgrasp-replicas-") as d:
        res = run(args, Path(d))
    res["run_time_s"] = time.perf_counter() - t0
    print(
        f"\nquadgrasp replicas behind a router: {args.clients} clients x {args.requests} plans, "
        f"640x480 mono8, replicas {' '.join(res['parameters']['service_args'])}, "
        f"{res['machine']['cpus']} CPUs\n"
    )
    for k, rnd in enumerate(res["rounds"]):
        for name in ("one_replica", "two_replicas"):
            r = rnd[name]
            lat = r["latency_ok_ms"]
            print(
                f"round {k + 1}, {r['replicas']} replica(s): {r['plans_per_s']:7.1f} plans/s, p50 "
                f"{lat['p50_ms']:6.1f} ms, p99 {lat['p99_ms']:6.1f} ms; ok {r['ok']}, error "
                f"{r['error']}, busy {r['busy']}, lost {r['lost']}, mismatched {r['mismatched']}; "
                f"by replica {r['by_service']}; CPU s/s "
                + ", ".join(f"{k} {v:.2f}" for k, v in r["cpu_s_per_s"].items())
            )
            for s in r["samples"]:
                print(f"    e.g. {s}")
    print(
        f"\nmedians: one replica {res['one_replica_plans_per_s_median']:.1f} plans/s, two "
        f"{res['two_replicas_plans_per_s_median']:.1f}; ratio two / one replica (median of "
        f"the rounds' ratios): {res['ratio']:.2f}x (per round "
        + ", ".join(f"{x:.2f}" for x in res["ratio_per_round"])
        + ")"
    )
    print(f"run time {res['run_time_s']:.0f} s; exit codes {res['exit_codes']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.out}")
    clean = all(
        r[n]["lost"] == 0 and r[n]["mismatched"] == 0
        for r in res["rounds"]
        for n in ("one_replica", "two_replicas")
    )
    return 0 if clean else 1


if __name__ == "__main__":
    raise SystemExit(main())
