"""Ranked alternatives: the cheapest acceptable grasps whose fingers go to different places.

Two grasps with contacts ``{p1, p2}`` and ``{q1, q2}`` are compared under the better matching of
their contacts (``p1``-``q1`` with ``p2``-``q2``, or ``p1``-``q2`` with ``p2``-``q1``: a grasp
and its mirror image are the same placement): their separation is the larger of the two contact
displacements under the matching that makes it smaller. They are distinct when the separation is
at least the finger width, i.e. at least one finger lands a whole finger width away.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def contact_separation(
    p1: FloatArray, p2: FloatArray, *, q1: tuple[float, float], q2: tuple[float, float]
) -> FloatArray:
    """Separation (px) of grasps ``(p1, p2)`` from one grasp ``(q1, q2)``.

    Parameters
    ----------
    p1, p2 : numpy.ndarray
        (N, 2) float64 contacts (x, y) of N grasps, px.
    q1, q2 : tuple of float
        The contacts of the grasp compared with, px.

    Returns
    -------
    numpy.ndarray
        (N,) float64: ``min(max(|p1-q1|, |p2-q2|), max(|p1-q2|, |p2-q1|))``.
    """
    d11 = np.hypot(p1[:, 0] - q1[0], p1[:, 1] - q1[1])
    d22 = np.hypot(p2[:, 0] - q2[0], p2[:, 1] - q2[1])
    d12 = np.hypot(p1[:, 0] - q2[0], p1[:, 1] - q2[1])
    d21 = np.hypot(p2[:, 0] - q1[0], p2[:, 1] - q1[1])
    same, swapped = np.maximum(d11, d22), np.maximum(d12, d21)
    sep: FloatArray = np.minimum(same, swapped)
    return sep


def distinct_best(
    cost: FloatArray, p1: FloatArray, p2: FloatArray, *, k: int, min_separation_px: float
) -> IntArray:
    """Greedy choice of up to ``k`` cheapest grasps that are pairwise distinct.

    In order of cost (ties: the given order), each grasp is taken when its separation from
    every grasp taken before is at least ``min_separation_px``; stops after ``k``.

    Parameters
    ----------
    cost : numpy.ndarray
        (N,) float64 costs, in candidate order.
    p1, p2 : numpy.ndarray
        (N, 2) float64 contacts, px.
    k : int
        Most grasps returned.
    min_separation_px : float
        The separation (see :func:`contact_separation`) that makes two grasps distinct.

    Returns
    -------
    numpy.ndarray
        (M,) int64 indices of the chosen grasps, best first, M <= k.
    """
    remaining = np.argsort(cost, kind="stable")
    chosen: list[int] = []
    while remaining.size and len(chosen) < k:
        i = int(remaining[0])
        chosen.append(i)
        rest = remaining[1:]
        sep = contact_separation(
            p1[rest], p2[rest], q1=(p1[i, 0], p1[i, 1]), q2=(p2[i, 0], p2[i, 1])
        )
        # Candidates too close to the one taken can never be taken: drop them now.
        remaining = rest[sep >= min_separation_px]
    return np.array(chosen, np.int64)
