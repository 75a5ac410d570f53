"""Contact sheets: a grid of frames of scenes, to look at what the generator makes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agrivln.data import SCENES
from agrivln.world._config import SceneParams
from agrivln.world._plan import plan_episode


def contact_sheet(
    scenes: Sequence[str] | None = None,
    seed: int = 1,
    *,
    views: int = 3,
    tile_size: tuple[int, int] = (320, 180),
    params: SceneParams | None = None,
) -> np.ndarray:
    """An RGB image: one row per scene, ``views`` frames of a seeded episode along each row.

    The frames are the expert's start, middle and end (the goal landmark in front) at
    ``tile_size``, each labelled with the scene and the goal landmark.
    """
    import cv2

    from agrivln.world._render import SceneRenderer

    rows = []
    for scene in scenes or SCENES:
        plan = plan_episode(scene, 1, seed, params)
        poses = plan.route.poses
        picks = [poses[round(i * (len(poses) - 1) / max(1, views - 1))] for i in range(views)]
        with SceneRenderer(plan.layout, tile_size) as renderer:
            tiles = [renderer.rgb(*pose) for pose in picks]
        goal = plan.layout.landmark(plan.route.landmark_id).name
        label = f"{scene}: goal {goal}"
        band = tiles[0][:22]
        band[:] = (band * 0.35).astype(np.uint8)
        cv2.putText(
            tiles[0],
            label,
            (6, 15),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.42,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
        rows.append(np.concatenate(tiles, axis=1))
    return np.concatenate(rows, axis=0)


def save_contact_sheet(
    path: str | Path, scenes: Sequence[str] | None = None, seed: int = 1, **kwargs: Any
) -> Path:
    """Write `contact_sheet` to ``path``: a 256-colour PNG (small), or JPEG by suffix."""
    from PIL import Image

    image = Image.fromarray(contact_sheet(scenes, seed, **kwargs))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() in (".jpg", ".jpeg"):
        image.save(path, quality=85)
    elif path.suffix.lower() == ".png":
        image.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)
    else:
        raise ValueError(f"contact sheet {path}: use a .png or .jpg file name")
    return path
