"""Every scene kind builds, is deterministic, and renders recognisable (non-blank) frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrivln.data import SCENES
from agrivln.world import SceneParams, build_layout
from agrivln.world._layout import blocked


@pytest.mark.parametrize("scene", SCENES)
def test_scene_builds_deterministically_with_named_landmarks(scene):
    a, b = build_layout(scene, 5), build_layout(scene, 5)
    assert a.prims == b.prims and a.landmarks == b.landmarks
    assert build_layout(scene, 6).prims != a.prims
    names = [lm.name for lm in a.landmarks]
    assert len(names) >= 3 and len(set(names)) == len(names)
    assert len({(lm.kind, lm.colour) for lm in a.landmarks}) == len(names)
    for lm in a.landmarks:  # a look-alike of each: its name, not its kind or colour, tells it apart
        assert any(o.kind == lm.kind or o.colour == lm.colour for o in a.landmarks if o != lm)
    assert 20 < len(a.prims) < 400
    for lm in a.landmarks:
        assert lm.name.startswith("the ") and lm.colour in lm.name
        # the approach side of every landmark is open, so a robot can stop in front of it
        d = lm.radius_m + 0.9
        assert not blocked(
            a, lm.x + d * math.cos(lm.approach_rad), lm.y + d * math.sin(lm.approach_rad), 0.25
        )


def test_unknown_scene_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown scene kind 'moon'"):
        build_layout("moon", 1)


def test_params_change_the_scene():
    few = build_layout("forest", 3, SceneParams(clutter=0.0))
    many = build_layout("forest", 3)
    assert len(few.prims) < len(many.prims)
    assert len(build_layout("forest", 3, SceneParams(landmarks=3)).landmarks) == 3


def test_every_scene_renders_varied_pixels():
    from agrivln.world._render import SceneRenderer

    means = []
    for scene in SCENES:
        layout = build_layout(scene, 2)
        lm = layout.landmarks[0]
        x = lm.x + 3 * math.cos(lm.approach_rad)
        y = lm.y + 3 * math.sin(lm.approach_rad)
        with SceneRenderer(layout, (160, 90)) as renderer:
            rgb = renderer.rgb(x, y, lm.approach_rad + math.pi)
        assert rgb.shape == (90, 160, 3) and rgb.dtype == np.uint8
        assert rgb.std() > 12, f"{scene} frame is nearly uniform"
        assert len(np.unique(rgb.reshape(-1, 3) // 16, axis=0)) > 20
        # sky above, ground below: the top and bottom rows differ
        assert np.abs(rgb[:10].mean((0, 1)) - rgb[-10:].mean((0, 1))).sum() > 20
        means.append(rgb.mean((0, 1)))
    # the six kinds do not all look alike
    spread = np.ptp(np.array(means), axis=0).max()
    assert spread > 25


def test_camera_fov_is_120_degrees_horizontally():
    from agrivln.world import DEFAULT_CONSTANTS

    fovy = DEFAULT_CONSTANTS.fovy_deg(640, 360)
    assert fovy == pytest.approx(88.5, abs=0.2)
    assert 2 * math.degrees(
        math.atan(math.tan(math.radians(fovy / 2)) * 640 / 360)
    ) == pytest.approx(120)


def test_the_built_camera_has_the_documented_field_of_view():
    from agrivln.world import DEFAULT_CONSTANTS
    from agrivln.world._render import build_model

    model = build_model(build_layout("farm", 1), size=(640, 360))
    assert float(model.cam_fovy[0]) == pytest.approx(DEFAULT_CONSTANTS.fovy_deg(640, 360), abs=0.01)


@pytest.mark.parametrize("seed", [1, 2])
def test_scene_features_are_built_to_be_seen_from_the_camera(seed):
    """What makes each kind recognisable from 0.38 m: the farm's crop rows and greenhouse
    benches stay under the camera, the garden's beds are densely planted, the village has houses
    beyond its walkable square, the mountain's terraces carry stone facings."""
    from agrivln.world import DEFAULT_CONSTANTS

    eye = DEFAULT_CONSTANTS.camera_height_m
    farm = build_layout("farm", seed)
    plants = [p for p in farm.prims if p.kind == "ellipsoid" and p.solid and p.size[0] < 0.3]
    assert len(plants) > 100  # single plants at a regular spacing on the near rows
    assert max(p.pos[2] + p.size[2] for p in plants) < eye
    ridges = [p for p in farm.prims if p.kind == "ellipsoid" and p.size[0] > 5]
    assert len(ridges) >= 10 and max(p.pos[2] + p.size[2] for p in ridges) < eye

    greenhouse = build_layout("greenhouse", seed)
    benches = [p for p in greenhouse.prims if p.kind == "box" and p.solid and p.size[0] == 3.2]
    assert len(benches) == 6 and all(p.pos[2] + p.size[2] < eye for p in benches)
    assert all(min(p.rgba[:3]) > 0.6 for p in benches)  # light, so they do not read as holes

    garden = build_layout("garden", seed)
    assert sum(1 for p in garden.prims if p.kind == "sphere") >= 4 * 36

    village = build_layout("village", seed)
    outside = [p for p in village.prims if p.kind == "box" and max(map(abs, p.pos[:2])) > 14.5]
    assert len(outside) >= 10 * 4 and not any(p.solid for p in outside)

    mountain = build_layout("mountain", seed)
    facings = [p for p in mountain.prims if p.kind == "box" and p.roll_rad > 0.2]
    assert len(facings) > 100


def test_a_prims_material_tag_names_its_kind_before_solid_or_group():
    """Perception's kind of a prim: its ``material`` tag first (a solid fence is a fence),
    then a group's landmark (a solid landmark stays a landmark), then ``obstacle``."""
    from agrivln.world._ground_truth import prim_kind
    from agrivln.world._layout import Prim

    layout = build_layout("farm", 1)

    def kind(**fields) -> str:
        return prim_kind(Prim("box", (1.0, 1.0, 0.5), (0.5, 0.5, 0.5), **fields), layout)

    assert kind(solid=True, material="fence") == "fence"
    assert kind(solid=True, material="tree", group="oak") == "tree"
    assert kind(solid=True, group="bench") == "landmark"
    assert kind(solid=True) == "obstacle"


def test_frame_sizes_past_the_offscreen_buffer_are_refused_either_way():
    """The world renders from 16x16 to 1280x720: a frame taller than 720 px is refused like
    one wider than 1280, so ``--size 640x1000`` fails at once."""
    from agrivln.world import LARGEST_FRAME
    from agrivln.world._config import frame_size_problem

    assert LARGEST_FRAME == (1280, 720)
    assert frame_size_problem((1280, 720)) is None
    assert "640x1000 is outside" in (frame_size_problem((640, 1000)) or "")
    assert frame_size_problem((640, 721)) is not None
    assert frame_size_problem((1281, 360)) is not None
    assert frame_size_problem((16, 15)) is not None
