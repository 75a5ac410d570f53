"""The world's ground truth: file formats, what `world generate --depth --segmentation` writes,
and `world:` perception finding it by the frame's bytes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agrivln.perception import (
    LABELS_FILE,
    PerceptionError,
    depth_png,
    ids_png,
    load_depth_estimator,
    load_segmenter,
    read_depth_png,
    read_ids_png,
    read_labels,
)


def test_depth_png_round_trip_in_millimetres():
    """Metres go to whole millimetres and back; NaN, inf and past 65.534 m read back as NaN."""
    depth = np.array([[0.3804, 12.5, np.nan], [65.534, 70.0, np.inf]], np.float32)
    back = read_depth_png(depth_png(depth))
    assert back[0, 0] == pytest.approx(0.380) and back[0, 1] == pytest.approx(12.5)
    assert back[1, 0] == pytest.approx(65.534)
    assert np.isnan(back[0, 2]) and np.isnan(back[1, 1]) and np.isnan(back[1, 2])
    ids = np.array([[0, 1, 700]], np.int32)
    assert (read_ids_png(ids_png(ids)) == ids).all()
    with pytest.raises(PerceptionError, match="16-bit greyscale PNG"):
        read_depth_png(b"not a png", "x.depth.png")


@pytest.fixture(scope="module")
def truth_dataset(tmp_path_factory):
    from agrivln.world import generate_dataset

    root = tmp_path_factory.mktemp("truth") / "syn"
    generate_dataset(
        root,
        2,
        scenes=["farm", "village"],
        size=(96, 54),
        workers=1,
        progress=False,
        depth=True,
        segmentation=True,
    )
    return root


def test_generate_writes_depth_and_segmentation_beside_each_frame(truth_dataset):
    """Every frame has its depth and id images; the label table marks ground and paths walkable
    and crops, fences, walls and landmarks not."""
    for episode in ("farm_1", "village_1"):
        frames = sorted((truth_dataset / episode / "frames").glob("*.jpg"))
        assert frames
        for frame in frames:
            assert frame.with_name(frame.stem + ".depth.png").is_file()
            assert frame.with_name(frame.stem + ".seg.png").is_file()
        table = {o.name: o for o in read_labels(truth_dataset / episode / LABELS_FILE)}
        assert table["ground"].walkable and table["ground"].id == 1
        assert all(not o.walkable for o in table.values() if o.kind == "landmark")
        data = json.loads((truth_dataset / episode / LABELS_FILE).read_text())
        assert data["format"] == "agrivln.segmentation/1"
    farm = {o.kind: o.walkable for o in read_labels(truth_dataset / "farm_1" / LABELS_FILE)}
    assert farm["crop"] is False and farm["fence"] is False and farm["path"] is True
    village = {o.kind: o.walkable for o in read_labels(truth_dataset / "village_1" / LABELS_FILE)}
    assert village["wall"] is False


def test_world_perception_reads_the_truth_of_a_frame_by_its_bytes(truth_dataset):
    """world:DIR finds a frame's depth (metres, sky NaN) and its labelled segments, which cover
    every non-sky pixel exactly once; the depth is MuJoCo's own, re-rendered here."""
    from agrivln.world import plan_episode
    from agrivln.world._render import SceneRenderer

    frame = truth_dataset / "farm_1" / "frames" / "frame_0'0.jpg"
    image = frame.read_bytes()
    depth = load_depth_estimator(f"world:{truth_dataset}").estimate(image)
    assert depth.metric and depth.size == (96, 54)
    assert np.isnan(depth.values[0]).any() and np.isfinite(depth.values[-1]).all()
    plan = plan_episode("farm", 1, 0)
    with SceneRenderer(plan.layout, (96, 54)) as renderer:
        exact = renderer.depth_m(*plan.pose_at(0))
        ids = renderer.object_ids(*plan.pose_at(0))
    finite = np.isfinite(exact)
    assert np.abs(depth.values[finite] - exact[finite]).max() <= 0.0006
    segments = load_segmenter("world:").segment(image)  # the root is registered already
    assert segments.traversable is not None and len(segments) == len(segments.traversable)
    cover = segments.masks.sum(axis=0)
    assert (cover[ids > 0] == 1).all() and (cover[ids == 0] == 0).all()
    ground = segments.names.index("ground")
    assert segments.traversable[ground] is True
    walkable = segments.masks[[i for i, t in enumerate(segments.traversable) if t]].any(axis=0)
    assert walkable[-1].mean() > 0.5  # the robot stands on walkable ground


def test_a_frame_without_truth_is_a_clear_error(tmp_path):
    """An unknown frame names the folders searched and the command that writes ground truth."""
    with pytest.raises(PerceptionError, match="world generate --depth"):
        load_depth_estimator(f"world:{tmp_path}").estimate(b"some other frame")
    with pytest.raises(ValueError, match="expected world:"):
        load_depth_estimator("midas:small")


def test_closed_loop_world_registers_the_truth_of_each_frame():
    """WorldEnv(truth=True) makes world: perception work on frames rendered live."""
    from agrivln.world import WorldEnv, plan_episode

    plan = plan_episode("garden", 1, 3)
    with WorldEnv(size=(64, 36), truth=True) as env:
        obs = env.reset(plan)
        depth = load_depth_estimator("world:").estimate(obs.image_jpeg)
        segments = load_segmenter("world:").segment(obs.image_jpeg)
    assert depth.size == (64, 36) and len(segments) >= 1
