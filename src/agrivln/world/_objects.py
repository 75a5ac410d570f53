"""Small builders of recognisable things out of primitives (sheds, crates, benches, trees...).

Every builder takes the ground-height function ``g``, a position, a yaw (the object's front
faces ``yaw``), colours and a landmark ``group``; it returns a list of [`Prim`][].
"""

from __future__ import annotations

import math
from collections.abc import Callable

from agrivln.world._layout import RGBA, Prim

Ground = Callable[[float, float], float]

COLOURS: dict[str, tuple[float, float, float]] = {
    "red": (0.82, 0.12, 0.1),
    "blue": (0.12, 0.3, 0.85),
    "yellow": (0.97, 0.82, 0.1),
    "orange": (0.98, 0.5, 0.08),
    "white": (0.93, 0.93, 0.9),
    "purple": (0.55, 0.18, 0.65),
}
"""Landmark colours: the words an instruction may use and their RGB."""

WOOD: RGBA = (0.5, 0.33, 0.18, 1.0)
STONE: RGBA = (0.6, 0.58, 0.55, 1.0)
DARK: RGBA = (0.15, 0.15, 0.15, 1.0)
METAL: RGBA = (0.55, 0.57, 0.6, 1.0)
LEAF: RGBA = (0.2, 0.5, 0.15, 1.0)


def rgba(name: str) -> RGBA:
    """The opaque RGBA of a landmark colour name."""
    r, g, b = COLOURS[name]
    return (r, g, b, 1.0)


def _local(x: float, y: float, yaw: float, fx: float, fy: float) -> tuple[float, float]:
    """World position of the point ``(fx, fy)`` given in the object's frame (front = +x)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * fx - s * fy, y + s * fx + c * fy


def box(
    g: Ground,
    x: float,
    y: float,
    yaw: float,
    hx: float,
    hy: float,
    hz: float,
    colour: RGBA,
    *,
    z: float = 0.0,
    solid: bool = False,
    group: str = "",
    mat: str = "",
) -> Prim:
    """A box standing on the ground (bottom at ``z`` above it)."""
    return Prim(
        "box", (x, y, g(x, y) + z + hz), (hx, hy, hz), colour, yaw, 0.0, 0.0, solid, group, mat
    )


def part(
    g: Ground,
    x: float,
    y: float,
    yaw: float,
    fx: float,
    fy: float,
    kind: str,
    size: tuple[float, ...],
    colour: RGBA,
    z: float,
    *,
    pitch: float = 0.0,
    roll: float = 0.0,
    group: str = "",
) -> Prim:
    """A non-solid decorative prim at offset ``(fx, fy)`` in the object's frame, centre height ``z``."""
    px, py = _local(x, y, yaw, fx, fy)
    return Prim(kind, (px, py, g(x, y) + z), size, colour, yaw, pitch, roll, False, group)


def shed(
    g: Ground, x: float, y: float, yaw: float, door: RGBA, wall: RGBA, roof: RGBA, group: str = ""
) -> list[Prim]:
    """A small shed with a door on its front face."""
    prims = [box(g, x, y, yaw, 1.1, 1.4, 1.1, wall, solid=True, group=group)]
    prims.append(part(g, x, y, yaw, 1.12, 0.0, "box", (0.03, 0.45, 0.85), door, 0.85, group=group))
    for side in (-1, 1):
        prims.append(
            part(
                g,
                x,
                y,
                yaw,
                side * 0.6,
                0.0,
                "box",
                (0.7, 1.5, 0.06),
                roof,
                2.45,
                pitch=side * 0.55,
                group=group,
            )
        )
    return prims


def tractor(g: Ground, x: float, y: float, yaw: float, body: RGBA, group: str = "") -> list[Prim]:
    """A tractor: body, cabin, two big and two small wheels (front = +x)."""
    prims = [box(g, x, y, yaw, 1.2, 0.55, 0.35, body, z=0.45, solid=True, group=group)]
    prims.append(part(g, x, y, yaw, -0.5, 0, "box", (0.45, 0.5, 0.45), body, 1.55, group=group))
    prims.append(
        part(
            g, x, y, yaw, -0.5, 0, "box", (0.4, 0.52, 0.3), (0.6, 0.75, 0.85, 1.0), 1.6, group=group
        )
    )
    for fx, r in ((-0.6, 0.6), (0.75, 0.38)):
        for side in (-1, 1):
            prims.append(
                part(
                    g,
                    x,
                    y,
                    yaw,
                    fx,
                    side * 0.72,
                    "cylinder",
                    (r, 0.15),
                    DARK,
                    r,
                    roll=math.pi / 2,
                    group=group,
                )
            )
    return prims


def tank(g: Ground, x: float, y: float, colour: RGBA, group: str = "") -> list[Prim]:
    """A round water tank on a low concrete plinth."""
    return [
        Prim("cylinder", (x, y, g(x, y) + 1.0), (0.8, 0.8), colour, 0, 0, 0, True, group),
        Prim("cylinder", (x, y, g(x, y) + 1.85), (0.82, 0.05), METAL, 0, 0, 0, False, group),
        Prim("cylinder", (x, y, g(x, y) + 0.1), (0.76, 0.1), STONE, 0, 0, 0, True, group),
    ]


def barrel(g: Ground, x: float, y: float, colour: RGBA, group: str = "") -> list[Prim]:
    """An oil barrel with a dark rim."""
    return [
        Prim("cylinder", (x, y, g(x, y) + 0.45), (0.3, 0.45), colour, 0, 0, 0, True, group),
        Prim("cylinder", (x, y, g(x, y) + 0.92), (0.31, 0.02), DARK, 0, 0, 0, False, group),
    ]


def crate(
    g: Ground, x: float, y: float, yaw: float, colour: RGBA, plants: bool = True, group: str = ""
) -> list[Prim]:
    """A crate, optionally with a few green plants on top."""
    prims = [box(g, x, y, yaw, 0.4, 0.3, 0.25, colour, solid=True, group=group)]
    if plants:
        for fx in (-0.2, 0.2):
            prims.append(part(g, x, y, yaw, fx, 0, "sphere", (0.17,), LEAF, 0.6, group=group))
    return prims


def cart(g: Ground, x: float, y: float, yaw: float, colour: RGBA, group: str = "") -> list[Prim]:
    """A low hand cart: a tub between two wheels, its long side towards ``yaw``, with a handle
    behind; the tub's floor is just off the ground."""
    prims = [box(g, x, y, yaw, 0.38, 0.62, 0.24, colour, z=0.03, solid=True, group=group)]
    for side in (-1, 1):
        prims.append(
            part(
                g,
                x,
                y,
                yaw,
                0.0,
                side * 0.68,
                "cylinder",
                (0.22, 0.05),
                DARK,
                0.22,
                roll=math.pi / 2,
                group=group,
            )
        )
    prims.append(
        part(
            g, x, y, yaw, -0.8, 0, "capsule", (0.03, 0.3), WOOD, 0.6, pitch=math.pi / 2, group=group
        )
    )
    return prims


def bench(g: Ground, x: float, y: float, yaw: float, colour: RGBA, group: str = "") -> list[Prim]:
    """A park bench whose seat faces ``yaw``, on two iron legs and a stone block in the middle."""
    prims = [box(g, x, y, yaw, 0.25, 0.8, 0.04, colour, z=0.42, solid=True, group=group)]
    prims.append(part(g, x, y, yaw, -0.25, 0, "box", (0.03, 0.8, 0.22), colour, 0.72, group=group))
    for fy in (-0.7, 0.7):
        prims.append(
            part(g, x, y, yaw, 0.0, fy, "box", (0.22, 0.04, 0.21), DARK, 0.21, group=group)
        )
    prims.append(part(g, x, y, yaw, 0.0, 0.0, "box", (0.2, 0.45, 0.2), STONE, 0.2, group=group))
    return prims


def sign(g: Ground, x: float, y: float, yaw: float, colour: RGBA, group: str = "") -> list[Prim]:
    """A signboard on a post, its face towards ``yaw``."""
    return [
        Prim("cylinder", (x, y, g(x, y) + 0.7), (0.06, 0.7), WOOD, 0, 0, 0, True, group),
        part(g, x, y, yaw, 0.08, 0, "box", (0.03, 0.45, 0.3), colour, 1.25, group=group),
    ]


def flag(g: Ground, x: float, y: float, yaw: float, colour: RGBA, group: str = "") -> list[Prim]:
    """A tall pole with a flag."""
    return [
        Prim("cylinder", (x, y, g(x, y) + 0.75), (0.05, 0.75), METAL, 0, 0, 0, True, group),
        part(
            g,
            x,
            y,
            yaw + math.pi / 2,
            0.53,
            0,
            "box",
            (0.5, 0.03, 0.32),
            colour,
            1.12,
            group=group,
        ),
    ]


def tent(g: Ground, x: float, y: float, yaw: float, colour: RGBA, group: str = "") -> list[Prim]:
    """A ridge tent opening towards ``yaw``."""
    prims = [box(g, x, y, yaw, 0.9, 0.7, 0.3, colour, solid=True, group=group)]
    for side in (-1, 1):
        prims.append(
            part(
                g,
                x,
                y,
                yaw,
                0,
                side * 0.38,
                "box",
                (0.9, 0.5, 0.03),
                colour,
                0.45,
                roll=side * 0.85,
                group=group,
            )
        )
    return prims


def can(g: Ground, x: float, y: float, yaw: float, colour: RGBA, group: str = "") -> list[Prim]:
    """A big watering can."""
    return [
        Prim("cylinder", (x, y, g(x, y) + 0.4), (0.3, 0.4), colour, 0, 0, 0, True, group),
        part(g, x, y, yaw, 0.45, 0, "capsule", (0.05, 0.28), colour, 0.6, pitch=0.9, group=group),
    ]


def parasol(g: Ground, x: float, y: float, colour: RGBA, group: str = "") -> list[Prim]:
    """A garden parasol with a table under it, its pole in a heavy round base."""
    return [
        Prim("cylinder", (x, y, g(x, y) + 0.03), (0.45, 0.03), DARK, 0, 0, 0, True, group),
        Prim("cylinder", (x, y, g(x, y) + 1.1), (0.04, 1.1), METAL, 0, 0, 0, True, group),
        Prim("ellipsoid", (x, y, g(x, y) + 2.1), (1.2, 1.2, 0.3), colour, 0, 0, 0, False, group),
        Prim(
            "cylinder",
            (x, y, g(x, y) + 0.7),
            (0.5, 0.03),
            (0.9, 0.9, 0.9, 1.0),
            0,
            0,
            0,
            True,
            group,
        ),
    ]


def cabinet(g: Ground, x: float, y: float, yaw: float, colour: RGBA, group: str = "") -> list[Prim]:
    """A tall tool cabinet."""
    return [
        box(g, x, y, yaw, 0.3, 0.5, 0.9, colour, solid=True, group=group),
        part(g, x, y, yaw, 0.31, 0, "box", (0.01, 0.01, 0.5), DARK, 0.9, group=group),
    ]


def well(g: Ground, x: float, y: float, roof: RGBA, group: str = "") -> list[Prim]:
    """A stone well with two posts and a coloured roof."""
    prims = [Prim("cylinder", (x, y, g(x, y) + 0.4), (0.7, 0.4), STONE, 0, 0, 0, True, group)]
    for side in (-1, 1):
        prims.append(
            part(g, x, y, 0, 0, side * 0.65, "box", (0.05, 0.05, 0.8), WOOD, 0.8, group=group)
        )
        prims.append(
            part(
                g,
                x,
                y,
                0,
                side * 0.45,
                0,
                "box",
                (0.5, 0.9, 0.04),
                roof,
                1.75,
                pitch=side * 0.6,
                group=group,
            )
        )
    return prims


def gate(g: Ground, x: float, y: float, yaw: float, colour: RGBA, group: str = "") -> list[Prim]:
    """A closed farm gate (a kick board at the bottom, bars above, between two posts), its
    face towards ``yaw``."""
    base = box(g, x, y, yaw, 0.06, 1.3, 0.5, colour, z=0.1, solid=True, group=group)
    prims = [Prim("box", base.pos, base.size, (0, 0, 0, 0), yaw, 0, 0, True, group)]
    prims.append(part(g, x, y, yaw, 0, 0, "box", (0.04, 1.3, 0.07), colour, 0.07, group=group))
    for z in (0.25, 0.6, 0.95):
        prims.append(part(g, x, y, yaw, 0, 0, "box", (0.04, 1.3, 0.05), colour, z, group=group))
    for fy in (-1.35, 1.35):
        prims.append(part(g, x, y, yaw, 0, fy, "box", (0.08, 0.08, 0.65), WOOD, 0.65, group=group))
    return prims


def hay(g: Ground, x: float, y: float, yaw: float, colour: RGBA, group: str = "") -> list[Prim]:
    """Two round bales wrapped in coloured film, one standing on the other."""
    return [
        Prim(
            "cylinder",
            (x, y, g(x, y) + 0.5 + 1.0 * k),
            (0.55, 0.5),
            colour,
            yaw,
            0,
            0,
            k == 0,
            group,
        )
        for k in (0, 1)
    ]


def tree(
    g: Ground,
    x: float,
    y: float,
    trunk_r: float,
    height: float,
    leaf: RGBA,
    *,
    solid: bool = True,
    round_top: bool = True,
) -> list[Prim]:
    """A tree: a trunk and a canopy (round, or a cone-like stack for conifers)."""
    z0 = g(x, y)
    trunk = (trunk_r, height / 2)
    prims = [
        Prim("cylinder", (x, y, z0 + height / 2), trunk, WOOD, 0, 0, 0, solid, material="tree")
    ]
    if round_top:
        prims.append(
            Prim(
                "ellipsoid",
                (x, y, z0 + height),
                (height * 0.32, height * 0.32, height * 0.28),
                leaf,
                material="tree",
            )
        )
    else:
        for i, frac in enumerate((0.45, 0.7, 0.92)):
            r = height * (0.3 - 0.08 * i)
            canopy = (r, r, height * 0.14)
            prims.append(
                Prim("ellipsoid", (x, y, z0 + height * frac), canopy, leaf, material="tree")
            )
    return prims


def rock(g: Ground, x: float, y: float, r: float, colour: RGBA, *, solid: bool = True) -> Prim:
    """A flattened boulder."""
    return Prim(
        "ellipsoid", (x, y, g(x, y) + r * 0.35), (r, r * 0.8, r * 0.6), colour, 0, 0, 0, solid
    )


def bush(g: Ground, x: float, y: float, r: float, colour: RGBA) -> Prim:
    """A low bush (solid: the robot goes round it)."""
    return Prim("ellipsoid", (x, y, g(x, y) + r * 0.5), (r, r, r * 0.7), colour, solid=True)


LANDMARK_KINDS: dict[str, tuple[str, str, float]] = {
    "shed": ("the {c} {n}", "shed", 1.8),
    "tractor": ("the {c} {n}", "tractor", 1.6),
    "tank": ("the {c} {n}", "water tank", 0.85),
    "barrel": ("the {c} {n}", "barrel", 0.35),
    "crate": ("the {c} {n} with plants on it", "crate", 0.5),
    "cart": ("the {c} {n}", "cart", 0.95),
    "bench": ("the {c} {n}", "bench", 0.85),
    "sign": ("the {c} {n}", "sign", 0.5),
    "flag": ("the {c} {n}", "flag", 0.5),
    "tent": ("the {c} {n}", "tent", 1.1),
    "can": ("the {c} {n}", "watering can", 0.75),
    "parasol": ("the {c} {n}", "parasol", 0.6),
    "cabinet": ("the tall {c} {n}", "cabinet", 0.6),
    "well": ("the {n} with the {c} roof", "well", 1.0),
    "gate": ("the {c} {n}", "gate", 1.4),
    "door": ("the {c} {n}", "door", 0.3),
    "hay": ("the {c} {n}", "wrapped bales", 0.6),
    "hut": ("the {n} with the {c} door", "hut", 1.8),
}
"""Landmark kinds: how an instruction names one (``{c}`` its colour, ``{n}`` its noun), the
noun, and the radius of its footprint (m)."""


def landmark_name(kind: str, colour: str) -> str:
    """What an instruction calls a landmark of ``kind`` and ``colour`` ("the red barrel")."""
    template, noun, _radius = LANDMARK_KINDS[kind]
    return template.format(c=colour, n=noun)


def landmark_prims(
    kind: str, g: Ground, x: float, y: float, yaw: float, colour: str, group: str
) -> list[Prim]:
    """The prims of a landmark of ``kind`` whose front faces ``yaw``."""
    c = rgba(colour)
    if kind in ("shed", "hut"):
        wall = (0.75, 0.7, 0.6, 1.0) if kind == "hut" else (0.55, 0.42, 0.3, 1.0)
        return shed(g, x, y, yaw, c, wall, (0.35, 0.3, 0.28, 1.0), group)
    makers = {
        "tractor": lambda: tractor(g, x, y, yaw, c, group),
        "tank": lambda: tank(g, x, y, c, group),
        "barrel": lambda: barrel(g, x, y, c, group),
        "crate": lambda: crate(g, x, y, yaw, c, True, group),
        "cart": lambda: cart(g, x, y, yaw, c, group),
        "bench": lambda: bench(g, x, y, yaw, c, group),
        "sign": lambda: sign(g, x, y, yaw, c, group),
        "flag": lambda: flag(g, x, y, yaw, c, group),
        "tent": lambda: tent(g, x, y, yaw, c, group),
        "can": lambda: can(g, x, y, yaw, c, group),
        "parasol": lambda: parasol(g, x, y, c, group),
        "cabinet": lambda: cabinet(g, x, y, yaw, c, group),
        "well": lambda: well(g, x, y, c, group),
        "gate": lambda: gate(g, x, y, yaw, c, group),
        "hay": lambda: hay(g, x, y, yaw, c, group),
    }
    if kind not in makers:
        raise KeyError(f"unknown landmark kind {kind!r}; known: {sorted(LANDMARK_KINDS)}")
    return makers[kind]()
