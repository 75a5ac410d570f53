"""`agrivln eval --method mde|tea` with world: perception, end to end against the local
OpenAI-compatible server, replay and closed loop; the viewer shows the alarm's map."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from agrivln.cli import app
from eval_args import eval_args

STL = (
    '<thought>t</thought><subtask_list>[{"step": 1, "subtask": "Walk to the landmark", '
    '"start_condition": "always", "end_condition": "The landmark is reached"}]</subtask_list>'
)


def _decision(action: str) -> str:
    return (
        f"<thought>looking</thought><action>[{action}]</action>"
        "<state>Subtask NO.1 changes from pending to doing</state>"
    )


def respond(request) -> str:
    """The server's answers: the STL, the classifier's labels, a second decision that turns,
    and FORWARD otherwise."""
    text = request.text
    if "Instruction:" in text and "Subtask List:" not in text:
        return STL
    if "Which segments can this robot cross?" in text:
        return "<traversable>1</traversable><non_traversable>2, 3, 4</non_traversable>"
    if "traversability map of the first" in text:
        return _decision("LEFT ROTATE")
    return _decision("FORWARD")


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    from agrivln.world import generate_dataset

    root = tmp_path_factory.mktemp("perception_eval") / "syn"
    generate_dataset(
        root,
        1,
        scenes=["farm"],
        seed=_seed_walking_into_the_crop(),
        size=(96, 54),
        workers=1,
        progress=False,
        depth=True,
        segmentation=True,
    )
    return root


def _seed_walking_into_the_crop() -> int:
    """A dataset seed whose farm_1 starts facing what cannot be crossed: heading north across
    the near rows of plants, walking straight on from its start pose, the first solid it meets within its
    closed-loop step limit is a crop row or a fence."""
    import math

    from agrivln.world import DEFAULT_CONSTANTS, blocked, plan_episode
    from agrivln.world._layout import clearance, footprint

    for seed in range(50):
        plan = plan_episode("farm", 1, seed)
        feet = tuple(
            f
            for p in plan.layout.prims
            if p.material in ("crop", "fence") and (f := footprint(p)) is not None
        )
        x, y, yaw = plan.route.start
        if math.sin(yaw) < 0.85:  # not north, across the near rows of plants (they run along x)
            continue
        step = DEFAULT_CONSTANTS.forward_step_m
        r = DEFAULT_CONSTANTS.robot_radius_m
        for i in range(1, 3 * len(plan.route.actions) + 10):
            px, py = x + i * step * math.cos(yaw), y + i * step * math.sin(yaw)
            mx, my = px - step / 2 * math.cos(yaw), py - step / 2 * math.sin(yaw)
            if blocked(plan.layout, mx, my, r) or blocked(plan.layout, px, py, r):
                here = (px - step * math.cos(yaw), py - step * math.sin(yaw))
                # stuck there, the row must be in the frame's bottom rows (0.32-0.40 m ahead)
                hit = min(clearance(feet, mx, my), clearance(feet, px, py)) < r
                if hit and clearance(feet, *here) <= 0.38:
                    return seed
                break  # something else first, or the row stays below the frame's bottom rows
    raise AssertionError("no farm_1 of seeds 0 to 49 faces a crop row or a fence")


def _eval(root, out, server, method, *options, closed=False):
    args = ["eval", *eval_args(root, out, server, method=method, llm="openai:test-llm")]
    for option in options:
        args += ["--agent-option", option]
    if closed:
        args.append("--closed-loop")
    result = CliRunner().invoke(app, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    record = json.loads((out / "episodes" / "farm_1.json").read_text())
    assert record["error"] is None, record["error"]
    return record


@pytest.mark.parametrize("closed", [False, True], ids=["replay", "closed_loop"])
def test_mde_with_world_depth(synthetic, tmp_path, chat_server, closed):
    """Every decision carries the ground-truth depth matrix (metres) and, in hybrid form, the
    colour map as a second image; the step record keeps the hint."""
    chat_server.responder = respond
    record = _eval(
        synthetic,
        tmp_path / "mde",
        chat_server,
        "mde",
        "depth_estimator=world:",
        "depth=hybrid",
        closed=closed,
    )
    assert record["agent"]["modules"]["depth_hint"]["estimator"] == "world:"
    hints = [s["extra"]["depth_hint"] for s in record["steps"]]
    assert hints and all(h["kind"] == "metric" and h["grid"] == "16x9" for h in hints)
    assert all(len(h["matrix"].splitlines()) == 9 for h in hints)
    decisions = [r for r in chat_server.requests if "Subtask List:" in r.text]
    assert len(decisions) == len(record["steps"])
    assert all("<depth_matrix>" in r.text and len(r.image_urls) == 2 for r in decisions)
    assert record["usage"]["model_calls"] == len(record["steps"]) + 1  # + the STL call


def test_tea_replay_asks_the_decision_vlm_to_classify(synthetic, tmp_path, chat_server):
    """With the decision VLM as classifier, forward steps cost a second call, counted per step
    and in the episode's usage."""
    chat_server.responder = respond
    record = _eval(synthetic, tmp_path / "tea", chat_server, "tea", "segmenter=world:")
    checked = [s for s in record["steps"] if s["extra"]["traversability"]["checked"]]
    assert checked
    for step in checked:
        alarm = step["extra"]["traversability"]
        assert alarm["classifier"] == "openai:test-vlm" and "classifier" in step["extra"]["calls"]
        assert step["usage"]["calls"] == 1 + 1 + (1 if alarm["alarm"] else 0)
    assert record["usage"]["model_calls"] > record["usage"]["decision_calls"]
    assert record["usage"]["model_calls"] == 1 + sum(s["usage"]["calls"] for s in record["steps"])


def test_tea_closed_loop_with_ground_truth_labels_and_the_viewer(synthetic, tmp_path, chat_server):
    """In closed loop with world: segments and labels, the alarm fires when walking at what
    cannot be crossed, the second answer (a turn) is what the robot does, and the viewer shows
    the map on exactly those steps."""
    chat_server.responder = respond
    out = tmp_path / "tea_cl"
    record = _eval(
        synthetic,
        out,
        chat_server,
        "tea",
        "segmenter=world:",
        "classifier_vlm=world:",
        closed=True,
    )
    fired = [s for s in record["steps"] if s["extra"]["traversability"]["alarm"]]
    assert fired, "walking forward in a farm never met a crop row or fence"
    for step in fired:
        alarm = step["extra"]["traversability"]
        assert alarm["first_answer"]["action"] == "[FORWARD]"
        assert alarm["second_answer"]["action"] == "[LEFT ROTATE]"
        assert step["action"] == "[LEFT ROTATE]" and alarm["map_png_base64"]
        assert "classifier" not in step["extra"]["calls"]
    site = tmp_path / "site"
    view = CliRunner().invoke(app, ["view", str(out), "--out", str(site)])
    assert view.exit_code == 0, view.output
    page = next(p for p in site.rglob("*.html") if "farm_1" in p.name)
    html = page.read_text()
    assert html.count('class="tmap"') == len(fired)
    assert html.count('class="flag alarm"') == len(fired)


def test_the_manifest_records_resolved_perception_and_a_resume_under_another_is_refused(
    synthetic, tmp_path, chat_server
):
    """The manifest keeps the depth hint with every default resolved (estimator, form, grid,
    style), so resuming the folder with another style (or, after an upgrade, another default
    estimator) is refused as any changed setting; the defaults are Depth Pro and the authors'
    style."""
    from agrivln.agents import DEFAULT_DEPTH_ESTIMATOR, perception_settings

    assert DEFAULT_DEPTH_ESTIMATOR == "hf:apple/DepthPro-hf"
    assert perception_settings("mde", None)["depth_hint"] == {
        "form": "matrix",
        "estimator": "hf:apple/DepthPro-hf",
        "grid": "16x9",
        "style": "authors",
    }
    assert perception_settings("agrivln", None) == {}
    chat_server.responder = respond
    out = tmp_path / "mde"
    _eval(synthetic, out, chat_server, "mde", "depth_estimator=world:")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["perception"]["depth_hint"] == {
        "form": "matrix",
        "estimator": "world:",
        "grid": "16x9",
        "style": "authors",
    }
    # A folder made when the default estimator was another one (the same options given):
    manifest["config"]["perception"]["depth_hint"]["estimator"] = "hf:an/older-default"
    (out / "manifest.json").write_text(json.dumps(manifest))
    args = ["eval", *eval_args(synthetic, out, chat_server, method="mde", llm="openai:test-llm")]
    again = CliRunner().invoke(app, [*args, "--agent-option", "depth_estimator=world:"])
    assert again.exit_code != 0
    assert "config.perception" in again.output and "hf:an/older-default" in again.output
    assert "config.agent_options" not in again.output
