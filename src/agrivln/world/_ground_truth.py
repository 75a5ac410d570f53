"""The world's ground truth for perception: which objects are walkable, per-pixel ids, depth.

Every rendered geom belongs to one **object** of the label table: the ground (all ground
geoms; walkable), each landmark (its ``group``; not walkable), and the rest of the scenery by
kind. A prim's kind is its ``material`` tag when it has one (``crop``, ``tree``, ``fence``,
``wall``, ``hedge``, ``water``, ``path``, ``soil``, ``grass``); otherwise ``path`` for a thin
non-solid prim lying on the ground (a track, gravel, a mat: its top at most
[`FLAT_TOP_M`][] above the ground), ``obstacle`` for a solid prim, ``scenery`` for anything
else that stands up (plants, canopies, backdrop walls). Walkable kinds are
[`WALKABLE_KINDS`][]; everything else is not.
"""

from __future__ import annotations

import numpy as np

from agrivln.perception import ROBOT_WALKABLE_KINDS, ObjectLabel
from agrivln.world._layout import Prim, SceneLayout

WALKABLE_KINDS = ROBOT_WALKABLE_KINDS["dog"]
"""Kinds a four-legged robot can walk on (perception's table of robot kinds, ``dog``)."""
FLAT_TOP_M = 0.05
"""A non-solid prim whose top is at most this high above the ground lies flat (walkable)."""
GROUND_GEOMS = ("ground", "outer")
"""Names of the renderer's ground geoms."""


def _half_height(prim: Prim) -> float:
    if prim.kind in ("box", "ellipsoid"):
        return float(prim.size[2])
    if prim.kind == "cylinder":
        return float(prim.size[1])
    if prim.kind == "capsule":
        return float(prim.size[1] + prim.size[0])
    return float(prim.size[0])


def prim_kind(prim: Prim, layout: SceneLayout) -> str:
    """The kind of one prim (see the module's rule)."""
    if prim.material:
        return prim.material
    if prim.group:
        return "landmark"
    if prim.solid:
        return "obstacle"
    top = prim.pos[2] + _half_height(prim) - layout.ground(prim.pos[0], prim.pos[1])
    return "path" if top <= FLAT_TOP_M else "scenery"


def object_table(layout: SceneLayout) -> tuple[ObjectLabel, ...]:
    """The label table of a layout: ids from 1, the ground first, then kinds, then landmarks."""
    kinds: list[str] = []
    groups: list[str] = []
    for prim in layout.prims:
        if prim.rgba[3] <= 0:
            continue
        if prim.group and not prim.material:
            if prim.group not in groups:
                groups.append(prim.group)
            continue
        kind = prim_kind(prim, layout)
        if kind not in kinds:
            kinds.append(kind)
    rows = [ObjectLabel(1, "ground", "ground", True)]
    for kind in [k for k in kinds if k != "ground"]:
        rows.append(ObjectLabel(len(rows) + 1, kind, kind, kind in WALKABLE_KINDS))
    for group in groups:
        rows.append(ObjectLabel(len(rows) + 1, group, "landmark", False))
    return tuple(rows)


def geom_objects(layout: SceneLayout, geom_names: list[str]) -> np.ndarray:
    """For each geom of the compiled model (by its name), its object id (0 for none)."""
    table = object_table(layout)
    by_name = {o.name: o.id for o in table}
    out = np.zeros(len(geom_names) + 1, np.int32)  # the last entry serves id -1 (no geom)
    for gid, name in enumerate(geom_names):
        if name in GROUND_GEOMS:
            out[gid] = by_name["ground"]
            continue
        index = int(name.rsplit("_", 1)[1]) if "_" in name else int(name[1:])
        prim = layout.prims[index]
        if prim.group and not prim.material:
            out[gid] = by_name[prim.group]
        else:
            out[gid] = by_name[prim_kind(prim, layout)]
    return out
