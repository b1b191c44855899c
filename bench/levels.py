"""The paper's Table I on this machine, plus the time of a normal plan.

For a 640x480 scene of each part class: per quadtree level 1..5, the points examined and the
median time to segment, expand and score every candidate through that level (early stopping
off); then the median time of a normal plan (early stopping on) and its ratio to
``cv2.threshold(Otsu) + cv2.findContours`` on the same image, measured in the same run (in
turns of 10 calls each, see ``bench._common.paired_median_ms``).

    .venv/bin/python bench/levels.py [--repeats N] [--out bench/results/levels.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path, and bench/logging.py would shadow
# the standard library's ``logging`` module (and bench/service.py the ``service`` package).
# The repository root goes there instead (for bench._common).
if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path[0] = str(Path(__file__).resolve().parent.parent)

import argparse
import json
import statistics

import cv2
import numpy as np

from bench._common import machine, median_ms, paired_median_ms
from planner_core import PlannerConfig, plan_grasp
from planner_core.scenes import SHAPE_CLASSES, SHAPE_NAMES, demo_scene

PAPER_TABLE_I = {
    1: (32, 0.093233),
    2: (128, 0.453123),
    3: (512, 1.20644),
    4: (2048, 2.4762),
    5: (8192, 7.79045),
}
TARGET_LEVEL5_MS = 10.0
TARGET_PLAN_MS = 5.0
TARGET_RATIO = 10.0


def otsu_contours(img: np.ndarray) -> object:
    """The baseline: one global Otsu threshold and the external contours."""
    _, binary = cv2.threshold(img, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    return cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)


def bench_shape(name: str, repeats: int) -> dict[str, object]:
    """All figures for one shape class."""
    img = np.ascontiguousarray(demo_scene(name).image)
    levels = []
    for level in range(1, 6):
        cfg = PlannerConfig(max_level=level, early_stop=False)
        result = plan_grasp(img, config=cfg)
        points = sum(s.candidates for s in result.levels)
        windows = result.levels[-1].windows if result.levels else 0
        ms = median_ms(lambda cfg=cfg: plan_grasp(img, config=cfg), repeats)
        levels.append({"level": level, "points": points, "windows": windows, "median_ms": ms})
    normal = plan_grasp(img)
    # In turns, so that the ratio does not carry the machine's drift between the two.
    plan_ms, base_ms = paired_median_ms(
        [lambda: plan_grasp(img), lambda: otsu_contours(img)], repeats
    )
    return {
        "shape": name,
        "class": SHAPE_CLASSES[name],
        "levels": levels,
        "normal_plan": {
            "median_ms": plan_ms,
            "status": normal.status,
            "level": normal.grasp.level if normal.grasp else None,
            "cost": normal.grasp.cost if normal.grasp else None,
        },
        "otsu_findcontours_median_ms": base_ms,
        "plan_over_otsu_ratio": plan_ms / base_ms,
    }


def main() -> int:
    """Run, print the table, write the JSON; exit 1 if a target is missed."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--repeats", type=int, default=40)
    p.add_argument("--out", type=Path, default=Path("bench/results/levels.json"))
    args = p.parse_args()
    shapes = [bench_shape(name, args.repeats) for name in SHAPE_NAMES]

    print("Table I: points examined and median time through each level (early stopping off),")
    print("640x480, segmentation included; paper = 'Implementation of Vision-Based Planar Grasp")
    print("Planning', Table I (mean of its scenes, a 2000s PC).\n")
    head = f"{'shape':16s}" + "".join(f"  L{lv} pts     ms" for lv in range(1, 6))
    print(head)
    for s in shapes:
        row = f"{s['shape']:16s}"
        for lv in s["levels"]:  # type: ignore[attr-defined]
            row += f"  {lv['points']:6d} {lv['median_ms']:6.2f}"
        print(row)
    paper = f"{'paper':16s}" + "".join(
        f"  {PAPER_TABLE_I[lv][0]:6d} {PAPER_TABLE_I[lv][1] * 1e3:6.0f}" for lv in range(1, 6)
    )
    print(paper)
    l5 = [s["levels"][-1]["median_ms"] for s in shapes]  # type: ignore[index]
    speedup = PAPER_TABLE_I[5][1] * 1e3 / statistics.median(l5)
    print(
        f"\nlevel-5 expansion: median over shapes {statistics.median(l5):.2f} ms, worst "
        f"{max(l5):.2f} ms (target < {TARGET_LEVEL5_MS:g}); {speedup:.0f}x the paper's 7.8 s"
    )
    print(f"\n{'shape':16s}  plan ms  level  otsu+contours ms  ratio")
    for s in shapes:
        n = s["normal_plan"]
        print(
            f"{s['shape']:16s}  {n['median_ms']:7.2f}  {n['level']!s:>5}  "  # type: ignore[index]
            f"{s['otsu_findcontours_median_ms']:16.3f}  {s['plan_over_otsu_ratio']:5.1f}"
        )
    plans = [s["normal_plan"]["median_ms"] for s in shapes]  # type: ignore[index]
    ratios = [s["plan_over_otsu_ratio"] for s in shapes]
    print(
        f"\nnormal plan: median over shapes {statistics.median(plans):.2f} ms, worst "
        f"{max(plans):.2f} ms (target < {TARGET_PLAN_MS:g}); ratio to Otsu+findContours "
        f"median {statistics.median(ratios):.1f}x, worst {max(ratios):.1f}x "  # type: ignore[type-var]
        f"(target < {TARGET_RATIO:g}x)"
    )
    met = {
        "level5_under_10ms": max(l5) < TARGET_LEVEL5_MS,
        "plan_under_5ms": max(plans) < TARGET_PLAN_MS,
        "ratio_under_10x": max(ratios) < TARGET_RATIO,  # type: ignore[type-var]
    }
    print("targets:", ", ".join(f"{k}={'met' if v else 'MISSED'}" for k, v in met.items()))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "machine": machine(),
                "repeats": args.repeats,
                "image_hw": [480, 640],
                "paper_table_i": {
                    str(k): {"points": v[0], "seconds": v[1]} for k, v in PAPER_TABLE_I.items()
                },
                "shapes": shapes,
                "summary": {
                    "level5_median_ms": statistics.median(l5),
                    "level5_worst_ms": max(l5),
                    "speedup_vs_paper_level5": speedup,
                    "plan_median_ms": statistics.median(plans),
                    "plan_worst_ms": max(plans),
                    "ratio_median": statistics.median(ratios),
                    "ratio_worst": max(ratios),
                },
                "targets_met": met,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"wrote {args.out}")
    return 0 if all(met.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
