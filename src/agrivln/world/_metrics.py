"""Closed-loop metrics on the robot's real trajectory (pure functions)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from agrivln.world._config import DEFAULT_CONSTANTS

Point = Sequence[float]


@dataclass(frozen=True, slots=True)
class ClosedLoopScore:
    """The closed-loop verdict on one episode.

    Attributes:
        success: 1 when the robot answered STOP within ``success_distance_m`` of the goal.
        ne_m: straight-line distance from the final position to the goal (m).
        path_length_m: metres the robot actually walked.
        spl: success weighted by path length (Anderson et al. 2018), with the expert's path
            length as the reference.
        ndtw: normalised dynamic time warping against the expert path (Ilharco et al. 2019).
        collisions: steps that hit a solid object (the robot stayed put).
        steps: decision steps taken.
    """

    success: int
    ne_m: float
    path_length_m: float
    spl: float
    ndtw: float
    collisions: int
    steps: int

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (the metric part of a run record's ``closed_loop``)."""
        return asdict(self)


def path_length_m(points: Sequence[Point]) -> float:
    """Length of the polyline through ``points`` (only x and y count)."""
    return float(sum(math.dist(a[:2], b[:2]) for a, b in itertools.pairwise(points)))


def resample(points: Sequence[Point], spacing_m: float = 0.25) -> np.ndarray:
    """Points every ``spacing_m`` along the polyline (first and last kept); shape ``(n, 2)``."""
    pts = np.asarray([p[:2] for p in points], dtype=float)
    if len(pts) == 0:
        raise ValueError("a path needs at least one point")
    out = [pts[0]]
    carry = 0.0
    for a, b in itertools.pairwise(pts):
        seg = float(np.linalg.norm(b - a))
        if seg == 0:
            continue
        d = spacing_m - carry
        while d <= seg:
            out.append(a + (b - a) * (d / seg))
            d += spacing_m
        carry = seg - (d - spacing_m)
    if np.linalg.norm(out[-1] - pts[-1]) > 1e-9:
        out.append(pts[-1])
    return np.asarray(out)


def ndtw(
    query: Sequence[Point],
    reference: Sequence[Point],
    threshold_m: float = DEFAULT_CONSTANTS.success_distance_m,
    spacing_m: float = 0.25,
) -> float:
    """Normalised dynamic time warping of ``query`` against ``reference``.

    nDTW = exp(-DTW(R, Q) / (|R| * d_th)) with Euclidean point distances, from Ilharco et al.,
    "General Evaluation for Instruction Conditioned Navigation using Dynamic Time Warping"
    (NeurIPS ViGIL workshop 2019). Both paths are first resampled every ``spacing_m`` so the
    score does not depend on how densely either was recorded; ``threshold_m`` is d_th (the
    success distance).
    """
    q, r = resample(query, spacing_m), resample(reference, spacing_m)
    dist = np.linalg.norm(q[:, None, :] - r[None, :, :], axis=2)
    n, m = dist.shape
    cost = np.full((n + 1, m + 1), np.inf)
    cost[0, 0] = 0.0
    for i in range(1, n + 1):
        row, prev, d = cost[i], cost[i - 1], dist[i - 1]
        for j in range(1, m + 1):
            row[j] = d[j - 1] + min(prev[j], row[j - 1], prev[j - 1])
    return float(math.exp(-cost[n, m] / (m * threshold_m)))


def closed_loop_metrics(
    trajectory: Sequence[Point],
    expert_path: Sequence[Point],
    goal: Point,
    stopped: bool,
    *,
    collisions: int = 0,
    steps: int | None = None,
    success_distance_m: float = DEFAULT_CONSTANTS.success_distance_m,
) -> ClosedLoopScore:
    """Score one closed-loop episode from what the robot did.

    Success: the robot answered STOP (``stopped``) with its final position within
    ``success_distance_m`` of ``goal`` (the R2R/VLN-CE rule, 2.0 m as in the A2A protocol).
    NE: straight-line distance from the final position to the goal. SPL: success x l / max(p, l)
    with p the walked length and l the expert's path length (Anderson et al. 2018, "On Evaluation
    of Embodied Navigation Agents"). nDTW: see [`ndtw`][].

    Args:
        trajectory: the robot's poses ``[x, y(, yaw)]`` from the start, one per step.
        expert_path: the expert's path ``[x, y]`` (waypoints or dense).
        goal: the goal ``[x, y]``.
        stopped: whether the episode ended with the agent's STOP.
        collisions: steps that hit something.
        steps: decision steps (defaults to ``len(trajectory) - 1``).
        success_distance_m: the success radius.
    """
    if not trajectory:
        raise ValueError("closed_loop_metrics needs a trajectory with at least the start pose")
    final = trajectory[-1]
    ne = math.dist(final[:2], goal[:2])
    success = int(bool(stopped) and ne <= success_distance_m)
    walked = path_length_m(trajectory)
    reference = path_length_m(expert_path)
    spl = (
        success * reference / max(walked, reference)
        if max(walked, reference) > 0
        else float(success)
    )
    return ClosedLoopScore(
        success=success,
        ne_m=round(ne, 3),
        path_length_m=round(walked, 3),
        spl=round(spl, 4),
        ndtw=round(ndtw(trajectory, expert_path, success_distance_m), 4),
        collisions=int(collisions),
        steps=int(steps if steps is not None else len(trajectory) - 1),
    )
