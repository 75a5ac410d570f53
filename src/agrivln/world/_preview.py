"""Contact sheets: a grid of frames of scenes, to look at what the generator makes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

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
        cv2.putText(
            tiles[0], label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 2, cv2.LINE_AA
        )
        cv2.putText(
            tiles[0],
            label,
            (6, 16),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
        rows.append(np.concatenate(tiles, axis=1))
    return np.concatenate(rows, axis=0)


def save_contact_sheet(path: str | Path, scenes=None, seed: int = 1, **kwargs) -> Path:
    """Write :func:`contact_sheet` to ``path`` (PNG or JPEG by suffix)."""
    import cv2

    image = contact_sheet(scenes, seed, **kwargs)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    params = (
        [cv2.IMWRITE_JPEG_QUALITY, 85]
        if path.suffix.lower() in (".jpg", ".jpeg")
        else [cv2.IMWRITE_PNG_COMPRESSION, 9]
    )
    if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), params):
        raise OSError(f"could not write the contact sheet to {path} (unknown image suffix?)")

    return path
