"""Plan latency with no recording, with Rerun, with MCAP and with both, in one run.

Each condition answers the same plan request (a 640x480 mono8 frame of the demo tray, stored as
the service stores camera frames) through the service's own handler, ``handle_plan``, with the
condition's sinks attached: decode, plan (traced when recording), build the reply, queue the
bundle. The sinks write in the recorder process meanwhile, as in the service. The four
conditions run in turn, in several rounds; prints the median over rounds of each condition's
p50/p99 and of its ratio to no recording in the same round, and the file size per plan; writes
``bench/results/logging.json``. Target: p50 with both sinks at most 1.3x no sinks.

Requests come back to back, so the recorder (about twice a plan's CPU per plan with both sinks)
falls behind and works all the time on the other core; its backlog here is sized to drop
nothing (the service's default, record_queue_depth = 64, would drop and count).

    .venv/bin/python bench/logging.py [--requests 300] [--rounds 5]
"""

from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path, and its name would shadow the
# standard library's ``logging`` module (and bench/service.py the ``service`` package).
# The repository root goes there instead (for bench._common).
if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

import argparse
import json
import os
import statistics
import tempfile
import time
from collections.abc import Callable

import cv2
import numpy as np
from quadgrasp_client.protocol import FrameInfo, PlanRequest

from bench._common import machine, pct
from service.config import ServiceConfig
from service.demo import demo_tray
from service.frames import FrameStore, StoredFrame
from service.handler import handle_plan
from service.sinks.open import writer_specs
from service.sinks.process import ProcessSinkHub, WriterSpec

TARGET_RATIO = 1.3


def run(
    name: str,
    make_specs: Callable[[Path], list[WriterSpec]],
    out: Path,
    n: int,
    store: FrameStore,
    config: ServiceConfig,
    payload: bytes,
) -> dict[str, object]:
    """Answer ``n`` requests with the condition's sinks; latency and file sizes."""
    specs = make_specs(out)
    # As in the service: the writers run in a recorder process behind a bounded queue.
    hub = ProcessSinkHub(specs, queue_depth=1024) if specs else None
    for _ in range(10):  # warm-up
        handle_plan(payload, None, store=store, config=config, sinks=hub)
    # Steady state: the recorder process has started (importing rerun takes seconds of CPU,
    # which the service pays once, before it announces itself) and written the warm-up.
    deadline = time.monotonic() + 120.0
    while hub is not None and hub.stats()["written"] < 10 and time.monotonic() < deadline:
        time.sleep(0.05)
    times: list[float] = []
    for i in range(n):
        t0 = time.perf_counter()
        handle_plan(payload, None, store=store, config=config, sinks=hub, sequence=i)
        times.append((time.perf_counter() - t0) * 1e3)
    t_close = time.perf_counter()
    stats = None
    if hub is not None:
        hub.close()
        stats = hub.stats()
    drain_s = time.perf_counter() - t_close
    files = sorted(p for p in out.iterdir() if p.is_file())
    size = sum(p.stat().st_size for p in files)
    return {
        "condition": name,
        "requests": n,
        "p50_ms": statistics.median(times),
        "p99_ms": pct(times, 99),
        "mean_ms": statistics.fmean(times),
        "recording": stats,
        "drain_after_last_request_s": drain_s,
        "files": [p.name for p in files],
        "bytes_total": size,
        "bytes_per_plan": size / (n + 10) if files else 0,
    }


def main() -> int:
    """Run every condition; print the table; write the JSON; exit 1 if the target is missed."""
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--requests", type=int, default=300)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--out", type=Path, default=Path("bench/results/logging.json"))
    args = p.parse_args()
    # As the service does (Service.start): one OpenCV thread per planning thread. OpenCV's pool
    # would otherwise keep a second core spinning, the one the recorder process writes on.
    cv2.setNumThreads(1)
    image = np.ascontiguousarray(demo_tray().image)
    store = FrameStore(4)
    info = FrameInfo("mono8", 0, time.time_ns(), width=image.shape[1], height=image.shape[0])
    store.put("cam0", StoredFrame(image.tobytes(), info))
    config = ServiceConfig(service_id="bench")
    payload = PlanRequest(camera="cam0", request_id="bench").to_json()

    def specs(d: Path, rrd: bool, mcap: bool) -> list[WriterSpec]:
        return writer_specs(
            ServiceConfig(
                service_id="bench",
                rrd=str(d / "bench.rrd") if rrd else None,
                mcap=str(d / "bench.mcap") if mcap else None,
            )
        )

    conditions: list[tuple[str, Callable[[Path], list[WriterSpec]]]] = [
        ("none", lambda d: specs(d, False, False)),
        ("rerun", lambda d: specs(d, True, False)),
        ("mcap", lambda d: specs(d, False, True)),
        ("both", lambda d: specs(d, True, True)),
    ]
    # Rounds of every condition in turn: this machine's speed drifts over seconds, so each
    # round's ratios compare conditions run moments apart; the figures are medians of rounds.
    rounds: list[list[dict[str, object]]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            row = []
            for name, make in conditions:
                out = Path(tmp) / f"{name}-{r}"
                out.mkdir()
                row.append(run(name, make, out, args.requests, store, config, payload))
            base_r = row[0]["p50_ms"]
            assert isinstance(base_r, float)
            for res in row:
                p50_r = res["p50_ms"]
                assert isinstance(p50_r, float)
                res["ratio_to_none"] = p50_r / base_r
            rounds.append(row)
            print(
                f"round {r + 1}: "
                + ", ".join(f"{x['condition']} {x['p50_ms']:.2f} ms" for x in row),
                flush=True,
            )
    results = []
    for i, (name, _) in enumerate(conditions):
        runs = [row[i] for row in rounds]
        results.append(
            {
                "condition": name,
                "rounds": runs,
                "p50_ms": statistics.median(float(x["p50_ms"]) for x in runs),  # type: ignore[arg-type]
                "p99_ms": statistics.median(float(x["p99_ms"]) for x in runs),  # type: ignore[arg-type]
                "ratio_to_none": statistics.median(
                    float(x["ratio_to_none"])
                    for x in runs  # type: ignore[arg-type]
                ),
                "bytes_per_plan": runs[0]["bytes_per_plan"],
                "dropped": sum(
                    int(x["recording"]["dropped"]) if isinstance(x["recording"], dict) else 0
                    for x in runs
                ),
            }
        )
    print(
        f"\nplan latency through handle_plan, demo tray 640x480 mono8, {args.requests} requests "
        f"per condition and round, {args.rounds} rounds, {os.cpu_count()} CPUs; medians of the "
        "rounds (ratio: median of each round's ratio)\n"
    )
    print(
        f"{'sinks':8s} {'p50 ms':>8s} {'p99 ms':>8s} {'x none':>7s} {'bytes/plan':>11s} "
        f"{'dropped':>8s}"
    )
    for res in results:
        print(
            f"{res['condition']!s:8s} {res['p50_ms']:8.3f} {res['p99_ms']:8.3f} "
            f"{res['ratio_to_none']:7.2f} {res['bytes_per_plan']:11.0f} {res['dropped']:8d}"
        )
    both = results[-1]["ratio_to_none"]
    assert isinstance(both, float)
    met = both <= TARGET_RATIO
    print(
        f"\ntarget: p50 with both sinks <= {TARGET_RATIO}x no sinks: {both:.2f}x, "
        f"{'met' if met else 'MISSED'}"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "machine": machine(),
                "requests": args.requests,
                "rounds": args.rounds,
                "conditions": results,
                "target": {
                    "both_p50_over_none_at_most": TARGET_RATIO,
                    "measured": both,
                    "met": met,
                },
            },
            indent=2,
        )
        + "\n"
    )
    print(f"wrote {args.out}")
    return 0 if met else 1


if __name__ == "__main__":
    raise SystemExit(main())
