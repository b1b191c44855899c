"""Soak: many concurrent clients for a long run while a camera streams, in two configurations.

Starts ``python -m service`` (a peer on a free loopback port, multicast scouting off, INFO
logging to a temp file), a ``CameraPublisher`` putting 640x480 mono8 frames at 30 Hz (the
frames cycle through a few different scenes, so each frame has its own plan), and N client
threads (one ``GraspClient`` each, client mode). Each client alternates between asking for a
frame it knows was published (``frame_id=``, published at least 100 ms earlier) and for the
latest frame, and checks every reply:

- ``mismatched``: a reply for another request (the client's request_id check), or for
  another frame than asked (``frame_id`` differs; for "latest", a frame older than the one
  this client last got, or newer than any the camera began to publish), or whose plan
  differs from the plan of the frame it names (the reply was computed on other pixels; the
  reference plans are the service's own, asked for with each scene in the query at the
  start of the phase, and the JSON says whether they equal this process's planner's);
- ``lost``: no reply within the query timeout (``GraspTimeout``);
- ``busy``: ``Busy`` replies, retried by the client after a short back-off (counted apart,
  not lost); ``error``: other error replies, by code.

Two phases a round: a shorter single-worker phase (``--workers 1 --processes 0``) and the
full configuration (planner processes), each with a service of its own. Each phase warms up
first, then reads the service's RSS (``VmRSS``; alone and with its child processes) before
and after the timed part. ``--rounds`` (3) pairs of phases, the order alternating (single
first in odd rounds): this machine's speed drifts by up to ~20 % over minutes, so one pair
can read well above or below the rest, and the speed-up is the median of the rounds' own
ratios. Targets: 0 lost and 0 mismatched in every phase, RSS growth under 10 % in every full
phase, and the median full throughput at least 1.6x the single-worker phase's. Prints
PASS/FAIL per target and writes ``bench/results/soak.json``.

    .venv/bin/python bench/soak.py [--clients 16] [--requests 1000] [--single-requests 250]
        [--rounds 3] [--quick] [--out bench/results/soak.json]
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
import multiprocessing as mp
import os
import shutil
import statistics
import tempfile
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from quadgrasp_client import CameraPublisher, GraspClient, PlanReply

from bench._common import (
    BUSY_BACKOFF_S,
    Tally,
    ask,
    cpu_s,
    load_average,
    machine,
    summary,
    tree_cpu_s,
    tree_rss,
)
from planner_core import plan_grasp
from planner_core.result import strip_timing
from planner_core.scenes import demo_scene
from service.process import ServiceProcess, start_service

CELL = "cell0"
CAMERA = "cam0"
FPS = 30.0
QUERY_TIMEOUT_S = 10.0
KNOWN_AGE_S = 0.1  # a "known" frame was published at least this long ago
FRAMES_KEPT = 32  # ~1 s of frames at 30 Hz: a known frame is still kept when its query runs
SCENES = [
    ("u_shape", 0.3),
    ("l_shape", 0.9),
    ("ellipse", 0.2),
    ("hexagon", 0.5),
    ("brace", 1.2),
    ("square", 0.1),
]
TARGET_SPEEDUP = 1.6
TARGET_RSS_GROWTH = 0.10
SINGLE_ARGS = ["--workers", "1", "--processes", "0"]
FULL_ARGS = ["--processes", "2"]


@dataclass
class Scene:
    """The frames the camera cycles through, and the plan each must get.

    The reference plans are the service's own, asked for at the start of each phase with
    the scene in the query (no stored frame involved): the planner's code may change on
    disk between phases while other work goes on in the tree. ``matches_local`` says whether
    they equal this process's own plans of the scenes.
    """

    images: list[np.ndarray]
    expected: list[Any]  # strip_timing(parts) after a JSON round trip, per image
    matches_local: bool = True

    @staticmethod
    def make() -> Scene:
        images = [np.ascontiguousarray(demo_scene(name, angle_rad=a).image) for name, a in SCENES]
        expected = [_parts(plan_grasp(im).to_dict()) for im in images]
        return Scene(images, expected)

    def take_reference(self, endpoint: str) -> None:
        """The service's plans of the scenes become the reference; they must all differ."""
        with GraspClient(CELL, connect=[endpoint], timeout_s=QUERY_TIMEOUT_S) as client:
            served = [_parts(client.plan("reference", image=im).raw) for im in self.images]
        self.matches_local = served == self.expected
        self.expected = served
        for i, e in enumerate(served):
            if e in served[:i]:
                raise RuntimeError(f"scene {SCENES[i]} plans like an earlier one")

    def matches(self, reply: PlanReply) -> bool:
        """The reply's plan is that of the frame it names."""
        return bool(strip_timing(reply.raw["parts"]) == self.expected[reply.frame_id % len(self)])

    def __len__(self) -> int:
        return len(self.images)


def _parts(reply: dict[str, Any]) -> Any:
    """A reply's parts without timings, as they read after a JSON round trip."""
    return strip_timing(json.loads(json.dumps(reply["parts"])))


class Camera:
    """Publishes the scenes in turn at ``FPS`` from its own thread; remembers what it sent."""

    def __init__(self, endpoint: str, scene: Scene) -> None:
        self._endpoint = endpoint
        self._scene = scene
        self._lock = threading.Lock()
        self._sent: list[tuple[int, float]] = []  # (frame_id, monotonic time), recent only
        self.latest = -1  # the newest frame published (publish() returned)
        # The newest frame whose publishing began: the service can have it, and answer with
        # it, before publish() returns and this thread gets the GIL back to note it.
        self.sending = -1
        self.published = 0
        self.late = 0  # frames sent more than one period late
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)

    def __enter__(self) -> Camera:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=30)

    def _run(self) -> None:
        try:
            with CameraPublisher(CAMERA, cell=CELL, connect=[self._endpoint]) as cam:
                t0 = time.monotonic()
                k = 0
                while not self._stop.is_set():
                    due = t0 + k / FPS
                    now = time.monotonic()
                    if due > now:
                        self._stop.wait(due - now)
                    elif now - due > 1 / FPS:
                        self.late += 1
                    self.sending = k
                    info = cam.publish(self._scene.images[k % len(self._scene)], frame_id=k)
                    with self._lock:
                        self._sent.append((info.frame_id, time.monotonic()))
                        del self._sent[: -4 * int(FPS)]
                        self.latest = info.frame_id
                        self.published += 1
                    k += 1
        except BaseException as exc:
            self._error = exc
            raise

    def known(self) -> int | None:
        """The newest frame published at least ``KNOWN_AGE_S`` ago (None before there is)."""
        if self._error is not None:
            raise RuntimeError(f"camera thread failed: {self._error!r}")
        cutoff = time.monotonic() - KNOWN_AGE_S
        with self._lock:
            for frame_id, t in reversed(self._sent):
                if t <= cutoff:
                    return frame_id
        return None


def one_query(
    client: GraspClient, camera: Camera, scene: Scene, i: int, last_latest: list[int], t: Tally
) -> None:
    """One plan query (busy replies retried after a back-off), checked and counted.

    ``last_latest`` holds the newest frame this client has had a reply for: the service
    kept it then, so a later query for the latest frame must not get an older one.
    """
    asked = camera.known() if i % 2 == 0 else None
    t0 = time.perf_counter()
    reply = ask(t, lambda: client.plan(CAMERA, frame_id=asked, timeout_s=QUERY_TIMEOUT_S))
    if reply is None:
        return
    dt = (time.perf_counter() - t0) * 1e3
    if asked is not None and reply.frame_id != asked:
        t.mismatch("frame_id", f"asked frame {asked}, got {reply.frame_id}")
        return
    if asked is None:
        newest = camera.sending
        if not last_latest[0] <= reply.frame_id <= newest:
            t.mismatch(
                "latest",
                f"latest frame {reply.frame_id}: not in [{last_latest[0]}, {newest}]",
            )
            return
    if reply.camera != CAMERA or not scene.matches(reply):
        t.mismatch("content", f"frame {reply.frame_id}: plan differs from the frame's own")
        return
    # The service has this frame now: a later "latest" reply must not be older.
    last_latest[0] = max(last_latest[0], reply.frame_id)
    t.answered(reply, dt)


def phase(
    name: str, service_args: list[str], clients: int, requests: int, warmup: int, tmp: Path
) -> dict[str, Any]:
    """One configuration: start the service and the camera, warm up, soak, measure."""
    scene = Scene.make()
    log_path = tmp / f"{name}.log"
    svc = start_service(
        *service_args,
        "--frames-per-camera",
        str(FRAMES_KEPT),
        service_id=f"svc-soak-{name}",
        cell=CELL,
        log_path=log_path,
    )
    exit_code: int | None = None
    try:
        scene.take_reference(svc.endpoint)
        with Camera(svc.endpoint, scene) as camera:
            result = _soak(svc, camera, scene, clients, requests, warmup)
            result["camera"] = {
                "fps": FPS,
                "published": camera.published,
                "late_frames": camera.late,
            }
    finally:
        exit_code = svc.stop()
    result["name"] = name
    result["service_plans_match_local_planner"] = scene.matches_local
    result["service_args"] = [*service_args, "--frames-per-camera", str(FRAMES_KEPT)]
    result["service_exit"] = exit_code
    if exit_code != 0:
        result["service_log_tail"] = svc.log().splitlines()[-30:]
    return result


def _soak(
    svc: ServiceProcess, camera: Camera, scene: Scene, clients: int, requests: int, warmup: int
) -> dict[str, Any]:
    """The client threads of one phase, with the RSS read around the timed part."""
    tallies = [Tally() for _ in range(clients)]
    warm = threading.Barrier(clients + 1)
    go = threading.Event()
    crashed: list[str] = []

    def run(t: Tally) -> None:
        try:
            with GraspClient(CELL, connect=[svc.endpoint], timeout_s=QUERY_TIMEOUT_S) as client:
                client.wait_for_service()
                while camera.known() is None:
                    time.sleep(0.02)
                scratch = Tally()
                last = [-1]
                for i in range(warmup):
                    one_query(client, camera, scene, i, last, scratch)
                warm.wait()
                go.wait()
                for i in range(requests):
                    one_query(client, camera, scene, i, last, t)
        except BaseException as exc:  # report it rather than hang the barrier
            crashed.append(f"{type(exc).__name__}: {exc}")
            warm.abort()

    threads = [
        threading.Thread(target=run, args=(t,), name=f"client-{i}") for i, t in enumerate(tallies)
    ]
    for th in threads:
        th.start()
    try:
        warm.wait(timeout=300)
    except threading.BrokenBarrierError:
        go.set()
        for th in threads:
            th.join()
        raise RuntimeError(f"client threads failed during warm-up: {crashed}") from None
    rss_start = tree_rss(svc.proc.pid)
    samples: list[tuple[float, int, int]] = []
    done = threading.Event()

    def sample_rss() -> None:
        t_start = time.perf_counter()
        while not done.wait(1.0):
            r = tree_rss(svc.proc.pid)
            samples.append((time.perf_counter() - t_start, r["service_kib"], r["total_kib"]))

    sampler = threading.Thread(target=sample_rss, name="rss", daemon=True)
    load_before = load_average()
    cpu_before = tree_cpu_s(svc.proc.pid)
    bench_cpu_before = cpu_s(os.getpid()) or 0.0
    t0 = time.perf_counter()
    go.set()
    sampler.start()
    for th in threads:
        th.join()
    wall = time.perf_counter() - t0
    done.set()
    sampler.join()
    rss_end = tree_rss(svc.proc.pid)
    cpu_after = tree_cpu_s(svc.proc.pid)
    bench_cpu = (cpu_s(os.getpid()) or 0.0) - bench_cpu_before
    if crashed:
        raise RuntimeError(f"client threads failed: {crashed}")
    with GraspClient(CELL, connect=[svc.endpoint], timeout_s=QUERY_TIMEOUT_S) as client:
        health = client.health(svc.service_id)

    every = Tally.combined(tallies)
    # The service and each of its children (a child started meanwhile from 0), and the bench.
    cpu_total = sum(v - cpu_before.get(k, 0.0) for k, v in cpu_after.items()) + bench_cpu
    return {
        # Everything on the machine that this soak runs (service, planners, clients, camera).
        "cores_used": cpu_total / wall,
        "cpu_ms_per_plan": cpu_total / max(every.ok, 1) * 1e3,
        "clients": clients,
        "requests_per_client": requests,
        "warmup_per_client": warmup,
        "requests": clients * requests,
        "wall_s": wall,
        "plans_per_s": every.ok / wall,
        "latency_ok_ms": summary(every.latencies_ms),
        "service_plan_ms": summary(every.plan_ms),
        **every.counts(),
        "mismatch_kinds": every.mismatch_kinds,
        "errors_by_code": every.errors_by_code,
        "samples": every.samples[:8],
        "rss_start": rss_start,
        "rss_end": rss_end,
        "rss_growth": {
            "service": rss_end["service_kib"] / rss_start["service_kib"] - 1,
            "total": rss_end["total_kib"] / rss_start["total_kib"] - 1,
        },
        "rss_peak_kib": {
            "service": max([s[1] for s in samples] + [rss_end["service_kib"]]),
            "total": max([s[2] for s in samples] + [rss_end["total_kib"]]),
        },
        "rss_samples_kib": [
            [round(t, 1), s, tot] for t, s, tot in samples[:: max(1, len(samples) // 60)]
        ],
        "cpu_s": {
            "service": cpu_after[str(svc.proc.pid)] - cpu_before.get(str(svc.proc.pid), 0.0),
            "children": {
                k: v - cpu_before.get(k, 0.0)
                for k, v in cpu_after.items()
                if k != str(svc.proc.pid)
            },
            "bench_process": bench_cpu,
        },
        "load_average_before": load_before,
        "load_average_after": load_average(),
        "service_health": {k: v for k, v in health.items() if k != "config"},
        "service_config": health.get("config"),
    }


def local_plan_ms(repeats: int = 15) -> dict[str, float]:
    """Median plan time (ms) of each scene here, and their mean."""
    out: dict[str, float] = {}
    for (name, angle), image in zip(SCENES, Scene.make().images, strict=True):
        plan_grasp(image)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            plan_grasp(image)
            times.append((time.perf_counter() - t0) * 1e3)
        out[f"{name}@{angle}"] = statistics.median(times)
    out["mean"] = statistics.fmean(out.values())
    return out


def _plan_for(plans: int, out: Any) -> None:
    """In a spawned process: plan the scene mix ``plans`` times (after a warm-up), one
    OpenCV thread as in the service's planner processes; put the plans per second."""
    import cv2

    cv2.setNumThreads(1)
    images = Scene.make().images
    for image in images:
        plan_grasp(image)
    t0 = time.perf_counter()
    for i in range(plans):
        plan_grasp(images[i % len(images)])
    out.put(plans / (time.perf_counter() - t0))


def planning_scaling(plans: int = 1000, rounds: int = 5) -> dict[str, Any]:
    """Plans per second of one planning process alone and of two at once (their sum), with
    nothing else running, in alternating rounds: how far this machine's two cores scale on
    planning alone, whatever the service does (the median of the rounds' ratios)."""
    ctx = mp.get_context("spawn")
    one: list[float] = []
    two: list[float] = []
    for _ in range(rounds):
        for n, into in ((1, one), (2, two)):
            out = ctx.Queue()
            procs = [ctx.Process(target=_plan_for, args=(plans, out)) for _ in range(n)]
            for proc in procs:
                proc.start()
            into.append(sum(out.get(timeout=300) for _ in procs))
            for proc in procs:
                proc.join()
    ratios = [b / a for a, b in zip(one, two, strict=True)]
    return {
        "one_process_plans_per_s": one,
        "two_processes_plans_per_s": two,
        "ratio_rounds": ratios,
        "ratio": statistics.median(ratios),
    }


def targets(rounds: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Each target: its description with the figures, and whether it is met."""
    phases = [r[name] for r in rounds for name in ("single", "full")]
    lost = [p["lost"] for p in phases]
    mismatched = [p["mismatched"] for p in phases]
    growth = {s: max(r["full"]["rss_growth"][s] for r in rounds) for s in ("service", "total")}
    speedups = [r["speedup"] for r in rounds]
    speedup = statistics.median(speedups)
    return {
        "no_lost": {
            "description": f"0 lost replies (single, full by round: {lost})",
            "met": not any(lost),
        },
        "no_mismatched": {
            "description": f"0 mismatched replies (single, full by round: {mismatched})",
            "met": not any(mismatched),
        },
        "rss_growth": {
            "description": f"service RSS growth < {TARGET_RSS_GROWTH:.0%} over each full soak "
            f"(at most: service alone {growth['service']:+.1%}, with planner processes "
            f"{growth['total']:+.1%})",
            "met": growth["service"] < TARGET_RSS_GROWTH and growth["total"] < TARGET_RSS_GROWTH,
        },
        "speedup": {
            "description": f"full throughput >= {TARGET_SPEEDUP}x single-worker, median of "
            f"{len(rounds)} rounds ({speedup:.2f}x; rounds "
            + ", ".join(f"{x:.2f}" for x in speedups)
            + ")",
            "met": speedup >= TARGET_SPEEDUP,
        },
    }


def paired(single: dict[str, Any], full: dict[str, Any]) -> dict[str, Any]:
    """One round: its two phases, their throughput ratio, and the ratio's ceiling (the cores
    over the cores the single phase keeps busy: its clients and camera share the cores)."""
    return {
        "single": single,
        "full": full,
        "speedup": full["plans_per_s"] / single["plans_per_s"],
        "speedup_ceiling": (os.cpu_count() or 1) / single["cores_used"],
    }


def print_phase(r: dict[str, Any]) -> None:
    """One phase's figures."""
    lat = r["latency_ok_ms"]
    print(
        f"{r['name']:>6s}: {' '.join(r['service_args'])}\n"
        f"        {r['clients']} clients x {r['requests_per_client']} queries in "
        f"{r['wall_s']:.1f} s: {r['plans_per_s']:.1f} plans/s, latency p50 "
        f"{lat['p50_ms']:.1f} ms, p99 {lat['p99_ms']:.1f} ms (the service's own plan time "
        f"p50 {r['service_plan_ms']['p50_ms']:.2f} ms)\n"
        f"        ok {r['ok']}, error {r['error']}, busy {r['busy']}, lost {r['lost']}, "
        f"mismatched {r['mismatched']}, other {r['other']}"
        + (f", errors {r['errors_by_code']}" if r["errors_by_code"] else "")
        + (f", mismatches {r['mismatch_kinds']}" if r["mismatch_kinds"] else "")
    )
    for s in ("service", "total"):
        k = f"{s}_kib"
        print(
            f"        RSS {s:7s}: start {r['rss_start'][k] / 1024:7.1f} MiB, end "
            f"{r['rss_end'][k] / 1024:7.1f} MiB ({r['rss_growth'][s]:+.1%}), peak "
            f"{r['rss_peak_kib'][s] / 1024:7.1f} MiB"
        )
    if not r["service_plans_match_local_planner"]:
        print(
            "        note: the service's plans differ from this process's planner (code changed?)"
        )
    cpu = r["cpu_s"]
    print(
        f"        CPU s per s of soak: service {cpu['service'] / r['wall_s']:.2f}, children "
        + ", ".join(f"{v / r['wall_s']:.2f}" for v in cpu["children"].values())
        + f"; bench process (clients, camera) {cpu['bench_process'] / r['wall_s']:.2f}; "
        f"in all {r['cores_used']:.2f} cores, {r['cpu_ms_per_plan']:.2f} ms of CPU a plan"
    )
    print(
        f"        camera: {r['camera']['published']} frames, {r['camera']['late_frames']} late; "
        f"load average {r['load_average_before']} -> {r['load_average_after']}"
    )
    for s in r["samples"]:
        print(f"        e.g. {s}")


def main() -> int:
    """Run both phases, print, write the JSON; exit 1 if a target is missed."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--clients", type=int, default=16, help="concurrent clients (threads)")
    p.add_argument("--requests", type=int, default=1000, help="queries per client, full phase")
    p.add_argument(
        "--single-requests", type=int, default=250, help="queries per client, single-worker phase"
    )
    p.add_argument("--warmup", type=int, default=20, help="untimed queries per client per phase")
    p.add_argument(
        "--quick",
        action="store_true",
        help="a short run: 4 clients, 100 / 50 queries, warm-up 25, one round",
    )
    p.add_argument("--full-args", default=" ".join(FULL_ARGS), help="service options, full phase")
    p.add_argument("--rounds", type=int, default=3, help="pairs of phases (order alternating)")
    p.add_argument("--out", type=Path, default=Path("bench/results/soak.json"))
    p.add_argument("--keep-logs", type=Path, help="copy the services' logs into this folder")
    args = p.parse_args()
    if args.quick:
        args.clients, args.requests, args.single_requests, args.warmup = 4, 100, 50, 25
        args.rounds = 1
    if min(args.clients, args.requests, args.single_requests, args.rounds) < 1 or args.warmup < 0:
        p.error("--clients, --requests, --single-requests and --rounds must be >= 1, --warmup >= 0")
    t_start = time.perf_counter()
    rounds = []
    with tempfile.TemporaryDirectory(prefix="quadgrasp-soak-") as d:
        tmp = Path(d)
        configs = {
            "single": (SINGLE_ARGS, args.single_requests),
            "full": (args.full_args.split(), args.requests),
        }
        for k in range(args.rounds):
            order = ("single", "full") if k % 2 == 0 else ("full", "single")
            run = {
                name: phase(
                    f"{name}-{k + 1}",
                    configs[name][0],
                    args.clients,
                    configs[name][1],
                    args.warmup,
                    tmp,
                )
                for name in order
            }
            rounds.append(paired(run["single"], run["full"]))
        if args.keep_logs is not None:
            args.keep_logs.mkdir(parents=True, exist_ok=True)
            for log in tmp.glob("*.log"):
                shutil.copy(log, args.keep_logs / log.name)
    tg = targets(rounds)
    local_ms = local_plan_ms()
    scaling = planning_scaling()
    speedups = [r["speedup"] for r in rounds]
    res = {
        "machine": machine(),
        "parameters": {
            "clients": args.clients,
            "requests_per_client": args.requests,
            "single_requests_per_client": args.single_requests,
            "warmup_per_client": args.warmup,
            "rounds": args.rounds,
            "quick": args.quick,
            "camera_fps": FPS,
            "image_hw": [480, 640],
            "encoding": "mono8",
            "scenes": [f"{n}@{a}" for n, a in SCENES],
            "known_frame_age_s": KNOWN_AGE_S,
            "query_timeout_s": QUERY_TIMEOUT_S,
            "busy_backoff_s": list(BUSY_BACKOFF_S),
        },
        # This process's planner on the scene mix, one thread, nothing else running: how
        # much of a query is planning (the faster the planner, the less parallel planning
        # can gain over one planning thread).
        "local_plan_ms_median": local_ms,
        # Two planning processes against one, nothing else running: the cores' own scaling.
        "planning_scaling": scaling,
        "rounds": rounds,
        "speedup": statistics.median(speedups),
        "speedup_rounds": speedups,
        "speedup_ceiling": statistics.median(r["speedup_ceiling"] for r in rounds),
        "targets": tg,
        "targets_met": all(t["met"] for t in tg.values()),
        "run_time_s": time.perf_counter() - t_start,
    }
    print(
        f"\nquadgrasp soak: 640x480 mono8 camera at {FPS:g} Hz, {res['machine']['cpus']} CPUs, "
        f"zenoh {res['machine']['eclipse_zenoh']}"
    )
    for k, r in enumerate(rounds):
        print(f"\nround {k + 1}:")
        print_phase(r["single"])
        print_phase(r["full"])
        print(
            f"        speed-up {r['speedup']:.2f}x; at most {r['speedup_ceiling']:.2f}x with no "
            f"more CPU a plan than the single phase ({os.cpu_count()} cores / "
            f"{r['single']['cores_used']:.2f} busy in it)"
        )
    print(
        f"\nspeed-up full / single, median of {len(rounds)} rounds: {res['speedup']:.2f}x "
        f"(rounds {', '.join(f'{x:.2f}' for x in speedups)}; a plan of the scene mix takes "
        f"{local_ms['mean']:.2f} ms here on one thread); ceiling {res['speedup_ceiling']:.2f}x"
    )
    print(
        f"planning alone (no service, no clients): two processes plan {scaling['ratio']:.2f}x "
        "the plans per second of one (rounds "
        + ", ".join(f"{x:.2f}" for x in scaling["ratio_rounds"])
        + "): what planner processes could gain with nothing else on the cores"
    )
    for k, v in tg.items():
        print(f"{'PASS' if v['met'] else 'FAIL'} {k}: {v['description']}")
    print(f"run time {res['run_time_s']:.0f} s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0 if res["targets_met"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
