"""Shared pieces of the scene builders: seeded looks, landmark placement, clutter, horizons."""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from typing import Any

import numpy as np

from agrivln.world import _objects as ob
from agrivln.world._layout import Landmark, Look, Placer, Prim, footprint, jitter

_FLAT = lambda x, y: 0.0  # noqa: E731
_AXES4 = (0.0, math.pi / 2, math.pi, -math.pi / 2)
Slot = tuple[float, float, float]  # x, y, facing
RGB = tuple[float, float, float]
Maker = Callable[[float, float], list[Prim]]
"""Builds a small thing standing at ``(x, y)``."""


def _rng(scene: str, seed: int) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(scene.encode()), int(seed)])


def _look(rng: np.random.Generator, ground1: RGB, ground2: RGB, **kw: Any) -> Look:
    """A seeded look: ground colours jittered, sky and sun varied (``ambient_add`` brightens)."""
    g1 = jitter(rng, ground1, 0.05)[:3]
    # the second checker colour follows the first, so the ground reads as one surface
    r2, g2_, b2 = (
        round(max(0.0, c + (b - a)), 3) for c, a, b in zip(g1, ground1, ground2, strict=True)
    )
    g2 = (r2, g2_, b2)
    az = rng.uniform(0, 2 * math.pi)
    el = rng.uniform(0.5, 1.2)
    sun = (
        round(math.cos(az) * math.cos(el), 3),
        round(math.sin(az) * math.cos(el), 3),
        round(-math.sin(el), 3),
    )
    sky_top = kw.pop("sky_top", jitter(rng, (0.3, 0.5, 0.85), 0.08)[:3])
    sky_bottom = kw.pop("sky_bottom", jitter(rng, (0.82, 0.88, 0.95), 0.05)[:3])
    ambient_add = float(kw.pop("ambient_add", 0.0))  # diffuse light under plastic film
    return Look(
        ground_rgb1=g1,
        ground_rgb2=g2,
        sky_top=sky_top,
        sky_bottom=sky_bottom,
        light_dir=sun,
        light_diffuse=round(float(rng.uniform(0.55, 0.85)), 3),
        ambient=round(float(rng.uniform(0.3, 0.45)) + ambient_add, 3),
        **kw,
    )


Look2 = tuple[str, str]
"""A landmark's kind and colour."""
# (kinds, colours) among n = 4 landmarks, and how often: every landmark shares its kind or its
# colour with another one (a look-alike), and the pair (kind, colour) names it alone.
_MIXES = (((2, 2), 0.3), ((2, 3), 0.25), ((3, 2), 0.25), ((2, 4), 0.1), ((4, 2), 0.1))


def has_lookalike(looks: list[Look2], index: int) -> bool:
    """Whether landmark ``index`` shares its kind or its colour with another of ``looks``."""
    kind, colour = looks[index]
    return any(k == kind or c == colour for i, (k, c) in enumerate(looks) if i != index)


def _landmark_looks(rng: np.random.Generator, kinds: list[str], n: int) -> list[Look2]:
    """Kinds and colours of ``n`` landmarks: each pair once, each landmark with a look-alike
    (another of its kind or of its colour), so that only the whole name tells them apart."""
    colours = list(ob.COLOURS)
    if n < 2:
        return [(kinds[int(rng.integers(len(kinds)))], colours[int(rng.integers(len(colours)))])][
            :n
        ]
    mixes = [m for m, _ in _MIXES]
    weights = np.array([w for _, w in _MIXES])
    for _ in range(200):
        n_kinds, n_colours = mixes[int(rng.choice(len(mixes), p=weights / weights.sum()))]
        n_kinds = max(1, min(n_kinds, len(kinds), n))
        n_colours = min(n_colours, len(colours), n)
        while n_kinds * n_colours < n:
            n_colours += 1
        ks = [kinds[int(i)] for i in rng.permutation(len(kinds))[:n_kinds]]
        cs = [colours[int(i)] for i in rng.permutation(len(colours))[:n_colours]]
        looks = [(ks[i % n_kinds], cs[i % n_colours]) for i in range(max(n_kinds, n_colours))]
        rest = [(k, c) for k in ks for c in cs if (k, c) not in looks]
        for i in rng.permutation(len(rest))[: max(0, n - len(looks))]:
            looks.append(rest[int(i)])
        looks = looks[:n]
        if all(has_lookalike(looks, i) for i in range(len(looks))):
            return [looks[int(i)] for i in rng.permutation(len(looks))]
    raise RuntimeError(f"no landmark mix of {n} with look-alikes among kinds {kinds}")


def _place_landmarks(
    rng: np.random.Generator,
    g: Callable[[float, float], float],
    slots: list[Slot],
    kinds: list[str],
    n: int,
    placer: Placer | None = None,
) -> tuple[list[Prim], list[Landmark]]:
    """Put ``n`` landmarks of ``kinds`` on distinct slots, each with a look-alike
    (`_landmark_looks`)."""
    # their own generator: the draws until every landmark has a look-alike vary in number
    looks = _landmark_looks(
        np.random.default_rng(int(rng.integers(2**31))), kinds, min(n, len(slots))
    )
    return _put_landmarks(rng, g, slots, looks, placer)


def _put_landmarks(
    rng: np.random.Generator,
    g: Callable[[float, float], float],
    slots: list[Slot],
    looks: list[Look2],
    placer: Placer | None = None,
    first: int = 0,
) -> tuple[list[Prim], list[Landmark]]:
    """Put landmarks of the given kinds and colours on distinct slots (ids from ``lm<first>``);
    a landmark goes near a look-alike placed before it more often than not, so that walking to
    one, the robot sees the other."""
    free = [int(i) for i in rng.permutation(len(slots))]
    order: list[int] = []
    for k in range(min(len(looks), len(slots))):
        near = [
            order[i] for i in range(k) if looks[i][0] == looks[k][0] or looks[i][1] == looks[k][1]
        ]
        if near and rng.random() < 0.85:
            ax, ay, _ = slots[near[0]]
            pick = min(free, key=lambda i: math.hypot(slots[i][0] - ax, slots[i][1] - ay))
        else:
            pick = free[0]
        free.remove(pick)
        order.append(pick)
    prims: list[Prim] = []
    marks: list[Landmark] = []
    for k, slot_index in enumerate(order):
        x, y, facing = slots[int(slot_index)]
        kind, colour = looks[k]
        lid = f"lm{first + k}"
        prims += ob.landmark_prims(kind, g, x, y, facing, colour, lid)
        radius = ob.LANDMARK_KINDS[kind][2]
        marks.append(
            Landmark(lid, ob.landmark_name(kind, colour), colour, kind, x, y, facing, radius)
        )
        if placer is not None:
            placer.reserve(x, y, radius + 0.3)
            for d in (1.5, 2.7, 3.9):
                placer.reserve(x + d * math.cos(facing), y + d * math.sin(facing), 0.9)
    return prims, marks


def _free_slots(
    rng: np.random.Generator, placer: Placer, h: float, r: float, count: int = 12
) -> list[Slot]:
    """Landmark spots away from the edge, each facing roughly towards the middle of the area."""
    slots: list[Slot] = []
    inner = h - 3.0
    for _ in range(count):
        spot = placer.spot(r, (-inner, inner, -inner, inner))
        if spot:
            facing = math.atan2(-spot[1], -spot[0]) + float(rng.uniform(-1.0, 1.0))
            slots.append((spot[0], spot[1], round(facing, 4)))
    return slots


def _horizon_trees(
    rng: np.random.Generator, g: ob.Ground, radius_m: float, count: int, leaf: RGB
) -> list[Prim]:
    prims: list[Prim] = []
    for i in range(count):
        a = 2 * math.pi * (i + rng.uniform(0, 0.6)) / count
        r = radius_m + rng.uniform(1, 6)
        prims += ob.tree(
            g,
            r * math.cos(a),
            r * math.sin(a),
            0.25,
            float(rng.uniform(4, 7)),
            jitter(rng, leaf, 0.06),
            solid=False,
        )
    return prims


def _clutter(
    rng: np.random.Generator,
    placer: Placer,
    g: ob.Ground,
    count: int,
    makers: list[Maker],
    feet: tuple[tuple[float, ...], ...],
) -> list[Prim]:
    prims: list[Prim] = []
    for _ in range(count):
        spot = placer.spot(0.45, feet=feet)
        if spot is None:
            continue
        make = makers[int(rng.integers(len(makers)))]
        prims += make(spot[0], spot[1])
    return prims


def _feet(prims: list[Prim]) -> tuple[tuple[float, ...], ...]:
    return tuple(f for f in (footprint(p) for p in prims) if f is not None)


def _small_things(rng: np.random.Generator, g: ob.Ground) -> list[Maker]:
    def bucket(x: float, y: float) -> list[Prim]:
        return [
            Prim(
                "cylinder",
                (x, y, g(x, y) + 0.18),
                (0.16, 0.18),
                jitter(rng, (0.4, 0.4, 0.45)),
                0,
                0,
                0,
                True,
            )
        ]

    def sack(x: float, y: float) -> list[Prim]:
        return [
            Prim(
                "ellipsoid",
                (x, y, g(x, y) + 0.2),
                (0.3, 0.22, 0.22),
                jitter(rng, (0.75, 0.68, 0.5)),
                float(rng.uniform(0, 3)),
                0,
                0,
                True,
            )
        ]

    def stone(x: float, y: float) -> list[Prim]:
        return [ob.rock(g, x, y, float(rng.uniform(0.15, 0.35)), jitter(rng, (0.5, 0.5, 0.48)))]

    def pallet(x: float, y: float) -> list[Prim]:
        return [
            ob.box(
                g,
                x,
                y,
                float(rng.uniform(0, 3)),
                0.5,
                0.4,
                0.07,
                jitter(rng, (0.6, 0.45, 0.28)),
                solid=True,
            )
        ]

    return [bucket, sack, stone, pallet]
