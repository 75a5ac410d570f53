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


def _place_landmarks(
    rng: np.random.Generator,
    g: Callable[[float, float], float],
    slots: list[Slot],
    kinds: list[str],
    n: int,
    placer: Placer | None = None,
) -> tuple[list[Prim], list[Landmark]]:
    """Put ``n`` landmarks of distinct kinds and colours on distinct slots."""
    order = rng.permutation(len(slots))[: min(n, len(slots), len(kinds))]
    chosen_kinds = [kinds[i] for i in rng.permutation(len(kinds))]
    colours = [list(ob.COLOURS)[i] for i in rng.permutation(len(ob.COLOURS))]
    prims: list[Prim] = []
    marks: list[Landmark] = []
    for k, slot_index in enumerate(order):
        x, y, facing = slots[int(slot_index)]
        kind, colour = chosen_kinds[k % len(chosen_kinds)], colours[k % len(colours)]
        lid = f"lm{k}"
        prims += ob.landmark_prims(kind, g, x, y, facing, colour, lid)
        name, radius = ob.LANDMARK_KINDS[kind]
        marks.append(Landmark(lid, name.format(c=colour), colour, kind, x, y, facing, radius))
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
