"""The six scene kinds, each a pure function of (seed, params) returning a [`SceneLayout`][]."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from agrivln.world import _objects as ob
from agrivln.world._config import SceneParams
from agrivln.world._layout import (
    Landmark,
    Placer,
    Prim,
    SceneLayout,
    Terrain,
    jitter,
    with_footprints,
)
from agrivln.world._scene_kit import (
    _AXES4,
    _FLAT,
    RGB,
    Look2,
    Slot,
    _clutter,
    _feet,
    _free_slots,
    _horizon_trees,
    _look,
    _place_landmarks,
    _put_landmarks,
    _rng,
    _small_things,
)


def farm(seed: int, params: SceneParams) -> SceneLayout:
    """Crop rows and furrows on both sides of a dirt track, a shed or a tractor, fenced edges.

    The rows are solid (the robot keeps to the track and the headlands); landmarks stand on
    the track's south edge and at its ends.
    """
    rng, g, h = _rng("farm", seed), _FLAT, params.half_size_m
    placer = Placer(rng, h)
    prims: list[Prim] = []
    crop = jitter(rng, (0.3, 0.6, 0.15), 0.05)[:3]
    spacing = float(rng.uniform(1.2, 1.45))
    row_half = h - 2.2
    soil = jitter(rng, (0.36, 0.25, 0.15), 0.03)
    for y0, count, step in ((1.0, 10, spacing), (-7.4, 4, -spacing)):
        for k in range(count):
            y = y0 + step * k
            if abs(y) > h - 0.8:
                break
            # A raised soil ridge (solid) carrying a low band of crop: the rows stay under the
            # 0.38 m camera, so a person sees the green rows and the dark furrows run off to the
            # horizon instead of one green wall.
            prims.append(
                Prim(
                    "ellipsoid",
                    (0.0, y, 0.0),
                    (row_half, 0.42, 0.16),
                    soil,
                    solid=True,
                    material="crop",
                )
            )
            shade = crop if k % 2 else (crop[0] * 0.75, crop[1] * 0.75, crop[2] * 0.75)
            if k < 3:  # single plants at a regular spacing on the near rows: a crop, not a hedge
                gap = float(rng.uniform(0.55, 0.7))
                for x in np.arange(-row_half + 0.4, row_half - 0.2, gap):
                    r = float(rng.uniform(0.19, 0.24))
                    prims.append(
                        Prim(
                            "ellipsoid",
                            (float(x), y, 0.15),
                            (r, r, r * 0.9),
                            jitter(rng, shade, 0.04),
                            solid=True,
                            material="crop",
                        )
                    )
            else:  # far rows: one band of crop (seen edge-on, single plants would not show)
                prims.append(
                    Prim(
                        "ellipsoid",
                        (0.0, y, 0.1),
                        (row_half, 0.24, 0.2),
                        jitter(rng, shade, 0.03),
                        material="crop",
                    )
                )
            prims.append(
                ob.box(
                    g,
                    0.0,
                    y + step / 2,
                    0,
                    row_half,
                    max(abs(step) / 2 - 0.42, 0.08),
                    0.004,
                    jitter(rng, (0.22, 0.14, 0.08), 0.02),
                )
            )
    prims.append(ob.box(g, 0.0, -1.35, 0, h, 1.6, 0.003, jitter(rng, (0.62, 0.52, 0.38), 0.04)))
    for side in (-1, 1):
        for x in np.arange(-h + 0.5, h, 3.0):
            prims.append(
                ob.box(
                    g,
                    float(x),
                    side * (h - 0.3),
                    0,
                    0.06,
                    0.06,
                    0.55,
                    ob.WOOD,
                    solid=True,
                    mat="fence",
                )
            )
        prims.append(
            ob.box(g, 0.0, side * (h - 0.3), 0, h, 0.03, 0.05, ob.WOOD, z=0.7, mat="fence")
        )
    slots: list[Slot] = [(float(x + rng.uniform(-1, 1)), -4.9, math.pi / 2) for x in (-9, -3, 3, 9)]
    slots += [(-h + 1.9, -1.3, 0.0), (h - 1.9, -1.3, math.pi)]
    lp, marks = _place_landmarks(
        rng,
        g,
        slots,
        ["shed", "tractor", "tank", "hay", "barrel", "cart"],
        params.landmarks,
        placer,
    )
    prims += lp
    for x, y, _ in slots:
        placer.reserve(x, y, 1.5)
    for x in np.arange(-h, h, 1.0):
        placer.reserve(float(x), -1.3, 0.6)
    n = round(6 * params.clutter)
    prims += _clutter(rng, placer, g, n, _small_things(rng, g), _feet(prims))
    prims += _horizon_trees(rng, g, h + 3, 14, (0.2, 0.45, 0.15))
    look = _look(
        rng, (0.45, 0.32, 0.2), (0.41, 0.29, 0.18), ground_texture="checker", ground_repeat=2.0
    )
    return with_footprints(
        SceneLayout("farm", seed, h, tuple(prims), tuple(marks), look, None, _AXES4, "field")
    )


def greenhouse(seed: int, params: SceneParams) -> SceneLayout:
    """Benches with plants in rows, aisles between them, crates; plastic walls on a metal frame."""
    rng, g = _rng("greenhouse", seed), _FLAT
    h = min(params.half_size_m, 10.0)
    placer = Placer(rng, h)
    prims: list[Prim] = []
    bench_top = jitter(rng, (0.78, 0.8, 0.82), 0.04)  # galvanised, light: reads from below too
    plant = (0.2, 0.55, 0.18)
    fruit = ob.rgba(["red", "orange", "yellow"][int(rng.integers(3))])
    tray = jitter(rng, (0.6, 0.62, 0.64), 0.03)
    pots = jitter(rng, (0.2, 0.2, 0.22), 0.03)
    for bx in (-4.6, 4.6):
        for by in (-5.0, 0.0, 5.0):
            # A low bench (top at 0.3 m, under the 0.38 m camera): its lit top, the trays and
            # the plants on them show from the aisle; a light skirt closes the dark space below.
            prims.append(ob.box(g, bx, by, 0, 3.2, 0.6, 0.03, bench_top, z=0.27, solid=True))
            prims.append(ob.box(g, bx, by, 0, 3.15, 0.55, 0.135, tray, z=0.0))
            for i in range(7):
                px, py = bx - 2.8 + i * 0.93, by + rng.uniform(-0.25, 0.25)
                prims.append(ob.box(g, px, py, 0, 0.2, 0.2, 0.06, pots, z=0.3))
                r = float(rng.uniform(0.26, 0.36))
                prims.append(
                    Prim(
                        "ellipsoid",
                        (px, py, 0.36 + r * 0.9),
                        (r, r, r * 1.3),
                        jitter(rng, plant, 0.08),
                    )
                )
                if i % 2 == 0:
                    prims.append(
                        Prim("sphere", (px + 0.1, py - 0.25, 0.36 + r * 1.2), (0.07,), fruit)
                    )
    film = (0.9, 0.95, 0.92, 0.3)
    for side in (-1, 1):
        prims.append(Prim("box", (side * (h + 0.05), 0, 1.8), (0.03, h, 1.8), film, 0, 0, 0, True))
        prims.append(Prim("box", (0, side * (h + 0.05), 1.8), (h, 0.03, 1.8), film, 0, 0, 0, True))
    prims.append(Prim("box", (0, 0, 3.7), (h, h, 0.02), (0.92, 0.96, 0.95, 0.25)))
    for k in np.arange(-h, h + 0.1, 2.5):
        for side in (-1, 1):
            prims.append(Prim("box", (float(k), side * h, 1.8), (0.04, 0.04, 1.8), ob.METAL))
            prims.append(Prim("box", (side * h, float(k), 1.8), (0.04, 0.04, 1.8), ob.METAL))
        prims.append(Prim("box", (float(k), 0, 3.6), (0.04, h, 0.05), ob.METAL))
    # Hanging baskets under the trusses (own rng, out of the robot's way): a view towards a
    # wall or down an empty aisle still shows plants growing under the frame.
    baskets = _rng("greenhouse-baskets", seed)
    for k in np.arange(-h + 1.25, h, 5.0):
        for y in (-7.5, -2.5, 2.5, 7.5):
            x, y = float(k), float(y + baskets.uniform(-0.6, 0.6))
            z = float(baskets.uniform(2.3, 2.7))
            prims.append(Prim("capsule", (x, y, (z + 3.55) / 2), (0.01, (3.55 - z) / 2), ob.METAL))
            prims.append(
                Prim("cylinder", (x, y, z), (0.22, 0.1), jitter(baskets, (0.45, 0.3, 0.18)))
            )
            prims.append(
                Prim("ellipsoid", (x, y, z - 0.12), (0.32, 0.32, 0.3), jitter(baskets, plant, 0.08))
            )
    slots: list[Slot] = []
    for y in (-7.8, -2.5, 2.5, 7.8):
        slots += [(-h + 1.3, y, 0.0), (h - 1.3, y, math.pi)]
    slots += [(0.0, h - 1.3, -math.pi / 2), (0.0, -h + 1.3, math.pi / 2)]
    lp, marks = _place_landmarks(
        rng, g, slots, ["crate", "barrel", "cart", "cabinet", "can"], params.landmarks, placer
    )
    prims += lp
    for x, y, _ in slots:
        placer.reserve(x, y, 1.2)

    def pot(x: float, y: float) -> list[Prim]:
        return [
            Prim(
                "cylinder", (x, y, 0.15), (0.15, 0.15), jitter(rng, (0.7, 0.35, 0.2)), 0, 0, 0, True
            ),
            Prim("sphere", (x, y, 0.4), (0.18,), jitter(rng, plant, 0.08)),
        ]

    def hose(x: float, y: float) -> list[Prim]:
        return [
            Prim(
                "capsule",
                (x, y, 0.03),
                (0.03, 0.8),
                jitter(rng, (0.2, 0.5, 0.25)),
                float(rng.uniform(0, 3)),
                math.pi / 2,
                0,
            )
        ]

    n = round(7 * params.clutter)
    prims += _clutter(rng, placer, g, n, [pot, hose, *_small_things(rng, g)[:2]], _feet(prims))
    look = _look(
        rng,
        (0.62, 0.62, 0.6),
        (0.55, 0.55, 0.53),
        ground_texture="checker",
        ground_repeat=1.2,
        sky_top=(0.75, 0.82, 0.88),
        sky_bottom=(0.92, 0.94, 0.95),
        ambient_add=0.12,
    )
    return with_footprints(
        SceneLayout(
            "greenhouse", seed, h, tuple(prims), tuple(marks), look, None, _AXES4, "greenhouse"
        )
    )


def forest(seed: int, params: SceneParams) -> SceneLayout:
    """Tree trunks and canopies, undergrowth, fallen logs, a misty light."""
    rng, g, h = _rng("forest", seed), _FLAT, params.half_size_m
    placer = Placer(rng, h)
    slots = _free_slots(rng, placer, h, 1.0)
    prims, marks = _place_landmarks(
        rng, g, slots, ["tent", "barrel", "sign", "flag", "crate"], params.landmarks, placer
    )
    conifer = bool(rng.integers(2))
    leaf = (0.12, 0.35, 0.12) if conifer else (0.22, 0.45, 0.14)
    for _ in range(30):
        spot = placer.spot(0.9)
        if spot:
            prims += ob.tree(
                g,
                *spot,
                float(rng.uniform(0.15, 0.35)),
                float(rng.uniform(4.5, 8)),
                jitter(rng, leaf, 0.06),
                round_top=not conifer,
            )
    for _ in range(4):
        spot = placer.spot(1.6)
        if spot:
            prims.append(
                Prim(
                    "capsule",
                    (spot[0], spot[1], 0.2),
                    (0.2, 1.3),
                    ob.WOOD,
                    float(rng.uniform(0, 3)),
                    math.pi / 2,
                    0,
                    True,
                )
            )
    for _ in range(round(22 * params.clutter)):
        spot = placer.spot(0.4)
        if spot:
            prims.append(
                ob.bush(
                    g, *spot, float(rng.uniform(0.15, 0.35)), jitter(rng, (0.2, 0.42, 0.15), 0.08)
                )
            )
    prims += _horizon_trees(rng, g, h + 1, 26, leaf)
    look = _look(
        rng,
        (0.28, 0.24, 0.13),
        (0.22, 0.3, 0.12),
        ground_texture="checker",
        ground_repeat=2.5,
        sky_top=(0.55, 0.62, 0.6),
        sky_bottom=(0.75, 0.8, 0.75),
        fog_rgb=(0.62, 0.68, 0.62),
        fog_start_m=8.0,
        fog_end_m=32.0,
    )
    return with_footprints(
        SceneLayout("forest", seed, h, tuple(prims), tuple(marks), look, None, (), "woods")
    )


def _mountain_height(seed: int) -> Callable[[float, float], float]:
    rng = _rng("mountain-terrain", seed)
    step_m, width_m = float(rng.uniform(0.35, 0.55)), float(rng.uniform(3.0, 4.5))
    ax, ph = float(rng.uniform(0.15, 0.35)), float(rng.uniform(0, 6.28))
    tilt = float(rng.uniform(-0.04, 0.04))

    def height(x: float, y: float) -> float:
        t = (y + 20.0) / width_m + 0.15 * math.sin(0.25 * x + ph)
        k, f = math.floor(t), t - math.floor(t)
        riser = min(1.0, max(0.0, (f - 0.8) / 0.2))
        smooth = riser * riser * (3 - 2 * riser)
        return step_m * (k + smooth) + ax * math.sin(0.3 * x + ph) + tilt * x

    return height


def _terrace_facings(seed: int, h: float, g: Callable[[float, float], float]) -> list[Prim]:
    """Dry-stone facings lying on each terrace riser of `_mountain_height`: flat strips on
    the slope itself (the robot walks over them as over the terrain), so the terraces read as
    grey steps across the green slope."""
    rng = _rng("mountain-terrain", seed)  # the same draws as _mountain_height
    step_m, width_m = float(rng.uniform(0.35, 0.55)), float(rng.uniform(3.0, 4.5))
    float(rng.uniform(0.15, 0.35))
    ph = float(rng.uniform(0, 6.28))
    colours = _rng("mountain-stone", seed)
    run_m = 0.2 * width_m
    half_slope = math.hypot(run_m, step_m) / 2
    roll = math.atan2(step_m, run_m)
    prims: list[Prim] = []
    reach = h + 5.0
    k_lo = math.floor((-reach + 20.0) / width_m) - 1
    k_hi = math.ceil((reach + 20.0) / width_m) + 1
    for k in range(k_lo, k_hi + 1):
        for x in np.arange(-reach, reach, 1.6):
            x = float(x)
            y = (k + 0.9 - 0.15 * math.sin(0.25 * x + ph)) * width_m - 20.0
            if abs(y) > reach:
                continue
            yaw = math.atan(-0.15 * 0.25 * width_m * math.cos(0.25 * x + ph))
            z = g(x, y) + 0.03
            stone = jitter(colours, (0.56, 0.5, 0.42), 0.08)
            prims.append(Prim("box", (x, y, z), (0.82, half_slope, 0.02), stone, yaw, 0.0, roll))
    return prims


def mountain(seed: int, params: SceneParams) -> SceneLayout:
    """A terraced slope (a height field) with rocks, shrubs, landmarks and far peaks."""
    rng, h = _rng("mountain", seed), params.half_size_m
    g = _mountain_height(seed)
    placer = Placer(rng, h)
    slots = _free_slots(rng, placer, h, 1.2)
    prims, marks = _place_landmarks(
        rng, g, slots, ["hut", "flag", "tank", "sign", "barrel"], params.landmarks, placer
    )
    for _ in range(round(16 * params.clutter)):
        spot = placer.spot(0.7)
        if spot:
            prims.append(
                ob.rock(
                    g, *spot, float(rng.uniform(0.25, 0.6)), jitter(rng, (0.5, 0.48, 0.45), 0.06)
                )
            )
    for _ in range(round(14 * params.clutter)):
        spot = placer.spot(0.4)
        if spot:
            prims.append(
                ob.bush(
                    g, *spot, float(rng.uniform(0.2, 0.4)), jitter(rng, (0.35, 0.45, 0.2), 0.06)
                )
            )
    top = g(0.0, h)
    for i in range(7):
        a = math.pi * (0.1 + 0.8 * i / 6) + rng.uniform(-0.1, 0.1)
        r = float(rng.uniform(45, 70))
        hx = float(rng.uniform(12, 22))
        hz = float(rng.uniform(10, 20))
        px, py = r * math.cos(a), r * math.sin(a)
        prims.append(
            Prim(
                "ellipsoid",
                (px, py, top - 2),
                (hx, hx * 0.8, hz),
                jitter(rng, (0.42, 0.42, 0.45), 0.05),
            )
        )
        prims.append(
            Prim(
                "ellipsoid",
                (px, py, top - 2 + hz * 0.72),
                (hx * 0.45, hx * 0.36, hz * 0.32),
                (0.95, 0.95, 0.97, 1.0),
            )
        )
    prims += _terrace_facings(seed, h, g)
    terrain = Terrain(h + 6.0, g, 96)
    look = _look(
        rng,
        (0.35, 0.5, 0.22),
        (0.42, 0.46, 0.28),
        ground_texture="checker",
        ground_repeat=1.2,
        sky_top=jitter(rng, (0.25, 0.45, 0.85), 0.05)[:3],
    )
    return with_footprints(
        SceneLayout("mountain", seed, h, tuple(prims), tuple(marks), look, terrain, (), "slope")
    )


def garden(seed: int, params: SceneParams) -> SceneLayout:
    """Lawn, gravel paths, flower beds, hedges and a bench among the landmarks."""
    rng, g = _rng("garden", seed), _FLAT
    h = min(params.half_size_m, 12.0)
    placer = Placer(rng, h)
    gravel = jitter(rng, (0.78, 0.72, 0.6), 0.04)
    prims: list[Prim] = [
        ob.box(g, 0, 0, 0, h, 1.4, 0.004, gravel),
        ob.box(g, 0, 0, 0, 1.4, h, 0.005, gravel),
    ]
    flower_colours = [ob.rgba(c) for c in ("red", "yellow", "purple", "white", "orange")]
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = sx * 6.4, sy * 6.4
            prims.append(ob.box(g, cx, cy, 0, 2.6, 2.6, 0.12, (0.36, 0.25, 0.15, 1.0), solid=True))
            # A clipped box-hedge edging round the bed, then a dense planting in two or three
            # colours: from the path the bed reads as a flower bed, not as a patch of soil.
            edging = jitter(rng, (0.14, 0.42, 0.14), 0.03)
            for ex, ey, hx, hy in ((0, 2.5, 2.6, 0.12), (0, -2.5, 2.6, 0.12)):
                prims.append(ob.box(g, cx + ex, cy + ey, 0, hx, hy, 0.16, edging))
                prims.append(ob.box(g, cx + ey, cy + ex, 0, hy, hx, 0.16, edging))
            bed_colours = [flower_colours[int(i)] for i in rng.choice(5, size=3, replace=False)]
            for i in range(6):
                for j in range(6):
                    fx = cx - 2.0 + 0.8 * i + rng.uniform(-0.15, 0.15)
                    fy = cy - 2.0 + 0.8 * j + rng.uniform(-0.15, 0.15)
                    prims.append(
                        Prim("ellipsoid", (fx, fy, 0.28), (0.3, 0.3, 0.12), (0.2, 0.5, 0.18, 1.0))
                    )
                    prims.append(
                        Prim(
                            "sphere",
                            (fx, fy, float(rng.uniform(0.4, 0.5))),
                            (float(rng.uniform(0.16, 0.22)),),
                            bed_colours[
                                (i + j) % 3 if rng.random() < 0.8 else int(rng.integers(3))
                            ],
                        )
                    )
    hedge = jitter(rng, (0.12, 0.38, 0.12), 0.04)
    for side in (-1, 1):
        prims.append(ob.box(g, 0, side * (h - 0.4), 0, h, 0.4, 0.6, hedge, solid=True, mat="hedge"))
        prims.append(ob.box(g, side * (h - 0.4), 0, 0, 0.4, h, 0.6, hedge, solid=True, mat="hedge"))
    slots: list[Slot] = []
    for d in (-9.8, -3.0, 3.0, 9.8):
        for side in (-1, 1):
            slots.append((d, side * 2.4, -side * math.pi / 2))
            slots.append((side * 2.4, d, math.pi if side > 0 else 0.0))
    slots = [s for s in slots if abs(s[0]) < 9 or abs(s[1]) < 9]
    lp, marks = _place_landmarks(
        rng, g, slots, ["bench", "cart", "parasol", "can", "sign"], params.landmarks, placer
    )
    prims += lp
    for x, y, _ in slots:
        placer.reserve(x, y, 1.0)
    for sx, sy in ((-1, -1), (1, 1)):
        prims += ob.tree(
            g, sx * 10.2, sy * 2.8, 0.2, float(rng.uniform(3.5, 5)), jitter(rng, (0.2, 0.5, 0.15))
        )
    prims += _horizon_trees(rng, g, h + 2, 14, (0.2, 0.5, 0.15))
    look = _look(
        rng, (0.3, 0.6, 0.2), (0.27, 0.55, 0.18), ground_texture="checker", ground_repeat=1.5
    )
    return with_footprints(
        SceneLayout("garden", seed, h, tuple(prims), tuple(marks), look, None, _AXES4, "garden")
    )


def village(seed: int, params: SceneParams) -> SceneLayout:
    """A street with house walls and coloured doors, a fence with a gate, a well and carts."""
    rng, g, h = _rng("village", seed), _FLAT, params.half_size_m
    placer = Placer(rng, h)
    prims: list[Prim] = [
        ob.box(g, 0, -0.5, 0, h, 3.0, 0.004, jitter(rng, (0.55, 0.52, 0.48), 0.04))
    ]
    colours = [list(ob.COLOURS)[i] for i in rng.permutation(len(ob.COLOURS))]
    marks: list[Landmark] = []
    n_doors = 2 if params.landmarks >= 4 else 1
    wall_colours = [(0.92, 0.88, 0.78), (0.85, 0.7, 0.5), (0.75, 0.73, 0.7)]
    for i, hx in enumerate((-8.5, 0.0, 8.5)):
        width = float(rng.uniform(2.6, 3.4))
        front_y = 3.6
        wall = jitter(rng, wall_colours[int(rng.integers(3))], 0.04)
        prims.append(
            Prim(
                "box",
                (hx, front_y + 2.5, 1.6),
                (width, 2.5, 1.6),
                wall,
                0,
                0,
                0,
                True,
                material="wall",
            )
        )
        roof = jitter(rng, (0.55, 0.25, 0.18), 0.05)
        for side in (-1, 1):
            prims.append(
                Prim(
                    "box",
                    (hx, front_y + 2.5 + side * 1.35, 3.85),
                    (width + 0.2, 1.55, 0.08),
                    roof,
                    0,
                    0,
                    side * -0.62,
                )
            )
        dx = hx + float(rng.uniform(-width + 0.9, width - 0.9))
        lid = f"lm{len(marks)}" if i < n_doors else ""
        door_rgba = ob.rgba(colours[i]) if lid else ob.WOOD
        prims.append(
            Prim("box", (dx, front_y - 0.02, 1.0), (0.5, 0.04, 1.0), door_rgba, 0, 0, 0, False, lid)
        )
        prims.append(  # a stone step in front of the door
            Prim("box", (dx, front_y - 0.2, 0.07), (0.6, 0.16, 0.07), ob.STONE, 0, 0, 0, True, lid)
        )
        for wx in (dx - 1.3, dx + 1.3):
            if abs(wx - hx) < width - 0.5:
                prims.append(
                    Prim("box", (wx, front_y - 0.02, 1.9), (0.4, 0.03, 0.4), (0.2, 0.25, 0.3, 1.0))
                )
        if lid:
            marks.append(
                Landmark(
                    lid,
                    ob.landmark_name("door", colours[i]),
                    colours[i],
                    "door",
                    dx,
                    front_y,
                    -math.pi / 2,
                    0.3,
                )
            )
            for d in (1.2, 2.4, 3.6):
                placer.reserve(dx, front_y - d, 0.9)
        placer.reserve(hx, front_y + 2.5, width + 0.5)
    gate_x = float(rng.uniform(-6, 6))
    fence_y = -6.5
    for x in np.arange(-h + 0.5, h, 2.0):
        if abs(x - gate_x) > 1.6:
            prims.append(
                ob.box(g, float(x), fence_y, 0, 0.07, 0.07, 0.6, ob.WOOD, solid=True, mat="fence")
            )
            prims.append(
                ob.box(
                    g,
                    float(x) + 1.0,
                    fence_y,
                    0,
                    1.0,
                    0.1,
                    0.04,
                    ob.WOOD,
                    z=0.8,
                    solid=abs(x + 1.0 - gate_x) > 2.1,
                    mat="fence",
                )
            )
    placer.reserve(0, fence_y, 0.0)
    slots = [(gate_x, fence_y, math.pi / 2)]
    extra_slots: list[Slot] = [
        (float(x + rng.uniform(-1, 1)), -3.8, math.pi / 2) for x in (-10, -4, 4, 10)
    ]
    extra_slots = [s for s in extra_slots if abs(s[0] - gate_x) > 2.5]
    for x in np.arange(-h, h, 1.0):
        placer.reserve(float(x), fence_y, 0.2)
    n_extra = min(max(0, params.landmarks - n_doors - 1), len(extra_slots))
    gate_look, extra_looks = _village_looks(rng, [m.colour for m in marks], n_extra)
    gp, gm = _put_landmarks(rng, g, slots, [gate_look], placer, first=len(marks))
    wp, wm = _put_landmarks(rng, g, extra_slots, extra_looks, placer, first=len(marks) + 1)
    marks += gm + wm
    prims += gp + wp
    n = round(6 * params.clutter)
    prims += _clutter(rng, placer, g, n, _small_things(rng, g), _feet(prims))
    prims += _horizon_trees(rng, g, h + 3, 12, (0.2, 0.45, 0.15))
    prims += _village_backdrop(_rng("village-backdrop", seed), h, wall_colours)
    look = _look(
        rng, (0.5, 0.45, 0.38), (0.45, 0.4, 0.33), ground_texture="checker", ground_repeat=2.0
    )
    return with_footprints(
        SceneLayout("village", seed, h, tuple(prims), tuple(marks), look, None, _AXES4, "village")
    )


def _village_backdrop(rng: np.random.Generator, h: float, wall_colours: list[RGB]) -> list[Prim]:
    """Houses just outside the walkable square, facing in: whichever way the robot looks past
    the fence or down the street, it sees a village (no effect on where it can walk)."""
    prims: list[Prim] = []
    for yaw in (0.0, math.pi / 2, -math.pi / 2):  # the south row, then the west and east ends
        for t in (-9.0, -2.5, 4.0, 10.0):
            if yaw != 0.0 and t > 6:
                continue
            width = float(rng.uniform(1.8, 2.6))
            height = float(rng.uniform(1.3, 1.8))
            depth = 2.0
            wall = jitter(rng, wall_colours[int(rng.integers(len(wall_colours)))], 0.04)
            roof = jitter(rng, (0.55, 0.25, 0.18), 0.05)
            # house frame: local x along the row, local y outwards
            ox, oy = -math.sin(yaw), -math.cos(yaw)  # outward unit vector (south first)
            cx = t * math.cos(yaw) + ox * (h + 1.2 + depth)
            cy = t * -math.sin(yaw) + oy * (h + 1.2 + depth)
            prims.append(Prim("box", (cx, cy, height), (width, depth, height), wall, yaw))
            for side in (-1, 1):
                prims.append(
                    Prim(
                        "box",
                        (cx + side * ox * 1.1, cy + side * oy * 1.1, 2 * height + 0.55),
                        (width + 0.2, 1.25, 0.08),
                        roof,
                        yaw,
                        0.0,
                        side * 0.62,
                    )
                )
            door = jitter(rng, (0.4, 0.26, 0.15), 0.04)
            fx, fy = cx - ox * (depth + 0.02), cy - oy * (depth + 0.02)
            prims.append(Prim("box", (fx, fy, 0.9), (0.45, 0.03, 0.9), door, yaw))
            for wx in (-1.1, 1.1):
                px, py = fx + wx * math.cos(yaw), fy - wx * math.sin(yaw)
                prims.append(
                    Prim("box", (px, py, 1.7), (0.35, 0.03, 0.3), (0.2, 0.25, 0.3, 1.0), yaw)
                )
    return prims


def _village_looks(
    rng: np.random.Generator, door_colours: list[str], n_extra: int
) -> tuple[Look2, list[Look2]]:
    """The gate's and the other landmarks' kinds and colours: the doors are look-alikes of each
    other; the gate and each other landmark share a colour with one landmark at least."""
    used = list(door_colours)
    fresh = [c for c in ob.COLOURS if c not in used]
    new_colour = None
    if len(used) > 1 and n_extra > 0 and rng.random() >= 0.6:
        new_colour = fresh[int(rng.integers(len(fresh)))]
    gate = ("gate", new_colour or used[int(rng.integers(len(used)))])
    used.append(gate[1])
    kinds = [["well", "cart", "barrel"][int(i)] for i in rng.permutation(3)]
    extras: list[Look2] = []
    for k in range(n_extra):
        colour = new_colour if k == 0 and new_colour else used[int(rng.integers(len(used)))]
        taken = {c for kind, c in extras if kind == kinds[k % 3]}
        if colour in taken:  # more landmarks than kinds: another colour already used
            colour = next((c for c in used if c not in taken), colour)
        extras.append((kinds[k % 3], colour))
    return gate, extras


SCENE_BUILDERS: dict[str, Callable[[int, SceneParams], SceneLayout]] = {
    "farm": farm,
    "greenhouse": greenhouse,
    "forest": forest,
    "mountain": mountain,
    "garden": garden,
    "village": village,
}


def build_layout(scene: str, seed: int, params: SceneParams | None = None) -> SceneLayout:
    """The layout of ``scene`` for ``seed`` (a pure function of its arguments).

    Raises:
        ValueError: when ``scene`` is not one of the six kinds.
    """
    if scene not in SCENE_BUILDERS:
        raise ValueError(f"unknown scene kind {scene!r}; choose one of {', '.join(SCENE_BUILDERS)}")
    return SCENE_BUILDERS[scene](int(seed), params or SceneParams())
