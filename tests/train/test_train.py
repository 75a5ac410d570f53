"""agrivln train end to end on a few generated episodes: checkpoint, resume, export, onnxruntime."""

from __future__ import annotations

import asyncio
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")  # the export at the end of every run (the train extra)

from agrivln.actions import AGENT_ACTIONS  # noqa: E402
from agrivln.agents import (  # noqa: E402
    Agent,
    CompactAgent,
    CompactCheckpointError,
    CompactPolicy,
    EpisodeStart,
)
from agrivln.data import Observation, load_dataset  # noqa: E402
from agrivln.train import (  # noqa: E402
    CompactNet,
    TrainError,
    TrainOptions,
    target_actions,
    train_policy,
)
from agrivln.world import generate_dataset  # noqa: E402


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory) -> Path:
    """Three short synthetic episodes at 48x27 (a few seconds to render)."""
    root = tmp_path_factory.mktemp("world") / "train"
    generate_dataset(
        root,
        3,
        scenes=["garden", "greenhouse", "mountain"],
        seed=77,
        size=(48, 27),
        workers=1,
        progress=False,
    )
    return root


def _options(dataset: Path, out: Path, **kwargs) -> TrainOptions:
    base = TrainOptions(
        datasets=(dataset,),
        out=out,
        val=dataset,
        epochs=1,
        width=32,
        height=18,
        max_tokens=24,
        hidden_size=16,
        batch_episodes=2,
        progress=False,
    )
    return replace(base, **kwargs)


def test_one_epoch_end_to_end_and_onnx_matches_torch(tiny_dataset, tmp_path):
    """One epoch writes the checkpoint, history, curve and policy; the exported ONNX, loaded
    through onnxruntime, gives the torch model's probabilities and actions on the same inputs,
    step after step (the recurrent state carried), and CompactAgent runs it."""
    result = train_policy(_options(tiny_dataset, tmp_path / "run"))
    run = tmp_path / "run"
    for name in ("checkpoint.pt", "history.json", "curve.png", "policy.onnx", "policy.json"):
        assert (run / name).is_file(), name
    assert len(result.history) == 1 and result.best_epoch == 1
    assert result.history[0].val_sr is not None and 0 <= result.history[0].val_sr <= 1
    meta = json.loads((run / "policy.json").read_text())
    assert meta["trained"]["dataset_seeds"] == [77] and meta["trained"]["episodes"] == 3
    assert meta["version"] == 2 and meta["language"] is True
    record = result.history[0]
    assert record.aux_loss is not None and record.aux_loss > 0
    assert 0 <= record.val_goal_column <= 1 and 0 <= record.val_goal_words <= 1
    policy = CompactPolicy.load(result.policy)
    state = torch.load(run / "checkpoint.pt", weights_only=False)
    colours, kinds = state["classes"]
    assert colours and kinds  # the goals' colours and kinds, from the world objects
    net = CompactNet(len(meta["vocab"]), 32, 18, 16, colours=len(colours), kinds=len(kinds))
    net.load_state_dict(state["best"]["model"])
    net.eval()
    episode = load_dataset(tiny_dataset).episodes[0]
    tokens = policy.encode(episode.instruction)
    hidden_onnx = policy.initial_state()
    hidden_torch = torch.zeros(1, 16)
    from agrivln.agents import frame_tensor

    for t in (0, 200, 400, 600):
        frame = frame_tensor(episode.frames.jpeg(t), 32, 18)
        probs, hidden_onnx = policy.step(frame, tokens, hidden_onnx)
        with torch.no_grad():
            logits, hidden_torch = net.step(
                torch.from_numpy(frame)[None], torch.from_numpy(tokens), hidden_torch
            )
        expected = torch.softmax(logits[0].double(), -1).numpy()
        np.testing.assert_allclose(probs, expected, atol=1e-5)
        np.testing.assert_allclose(hidden_onnx, hidden_torch.numpy(), atol=1e-5)
        assert int(np.argmax(probs)) == int(np.argmax(expected))

    async def run_agent():
        agent = CompactAgent(checkpoint=result.policy)
        obs = Observation(episode.id, 0, 0, episode.frames.jpeg(0))
        await agent.start(EpisodeStart.of(episode, obs))
        assert isinstance(agent, Agent)
        return await agent.act(obs), agent.episode_record()

    decision, record = asyncio.run(run_agent())
    probs_table = json.loads(decision.raw_text)
    assert list(probs_table) == [a.value for a in AGENT_ACTIONS]
    assert abs(sum(probs_table.values()) - 1) < 1e-3
    assert decision.action.value == max(probs_table, key=probs_table.get)
    assert record["checkpoint"]["sha256"] == policy.sha256


def test_language_free_policy_never_sees_the_instruction(tiny_dataset, tmp_path):
    """--no-language trains the same network with no words in: its graph has no tokens input,
    its metadata says so and keeps no vocabulary, and its answers are the same whatever the
    instruction (compact-nolang runs it; compact-nolang refuses a policy that reads words)."""
    result = train_policy(_options(tiny_dataset, tmp_path / "run", language=False))
    meta = json.loads(result.policy.with_suffix(".json").read_text())
    assert meta["language"] is False and meta["vocab"] == ["<pad>", "<unk>"]
    policy = CompactPolicy.load(result.policy)
    assert sorted(i.name for i in policy._session.get_inputs()) == ["frame", "hidden"]
    episode = load_dataset(tiny_dataset).episodes[0]

    async def answers(instruction: str) -> list[str]:
        agent = CompactAgent(checkpoint=result.policy, method="compact-nolang", language_free=True)
        obs = Observation(episode.id, 0, 0, episode.frames.jpeg(0))
        await agent.start(EpisodeStart(instruction, episode.id, episode.scene, obs))
        out = []
        for t in (0, 200, 400):
            decision = await agent.act(Observation(episode.id, t, t // 200, episode.frames.jpeg(t)))
            out.append(decision.raw_text)
        assert agent.episode_record()["method"] == "compact-nolang"
        return out

    assert asyncio.run(answers(episode.instruction)) == asyncio.run(answers("turn left twice"))
    with_words = train_policy(_options(tiny_dataset, tmp_path / "words", val=None))
    with pytest.raises(CompactCheckpointError, match="compact-nolang is the language-free"):
        CompactAgent(checkpoint=with_words.policy, method="compact-nolang", language_free=True)


def test_without_aux_targets_the_loss_is_the_actions_only(tiny_dataset, tmp_path):
    """--aux-weight 0 trains on the expert's actions alone (no auxiliary loss recorded)."""
    result = train_policy(_options(tiny_dataset, tmp_path / "run", val=None, aux_weight=0.0))
    assert result.history[0].aux_loss is None


def test_resume_gives_the_weights_of_an_uninterrupted_run(tiny_dataset, tmp_path):
    """Two epochs in one go equal one epoch, then a resumed second one (same seed): training is
    deterministic and the checkpoint holds all it needs."""
    straight = train_policy(_options(tiny_dataset, tmp_path / "a", epochs=2, val=None))
    train_policy(_options(tiny_dataset, tmp_path / "b", epochs=1, val=None))
    resumed = train_policy(_options(tiny_dataset, tmp_path / "b", epochs=2, val=None))
    assert straight.resumed_from == 0 and resumed.resumed_from == 1
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)["model"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert [r.loss for r in straight.history] == [r.loss for r in resumed.history]


def test_resume_with_other_settings_is_refused(tiny_dataset, tmp_path):
    """A run folder holding a run with another seed is not silently continued."""
    train_policy(_options(tiny_dataset, tmp_path / "run", val=None))
    with pytest.raises(TrainError, match=r"other settings \(seed: 0 -> 5\)"):
        train_policy(_options(tiny_dataset, tmp_path / "run", val=None, seed=5, epochs=2))


def test_checkpoint_of_another_version_is_refused(tiny_dataset, tmp_path):
    """A training checkpoint and a policy's metadata of another version each get a clear error."""
    run = tmp_path / "run"
    result = train_policy(_options(tiny_dataset, run, val=None))
    state = torch.load(run / "checkpoint.pt", weights_only=False)
    state["version"] = 999
    torch.save(state, run / "checkpoint.pt")
    with pytest.raises(TrainError, match="checkpoint version 999"):
        train_policy(_options(tiny_dataset, run, val=None, epochs=2))
    meta = json.loads(result.policy.with_suffix(".json").read_text())
    meta["version"] = 999
    result.policy.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(CompactCheckpointError, match=r"version 999.*train it again"):
        CompactPolicy.load(result.policy)


def test_dataset_without_usable_episodes_is_refused(tmp_path, episode_factory):
    """An empty folder and a dataset whose episodes lack frames both say which folder and why."""
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(TrainError, match=r"--dataset .*empty: no usable episode"):
        train_policy(_options(empty, tmp_path / "run"))
    path = episode_factory("farm_1", frames=False)
    with pytest.raises(TrainError, match=r"no usable episode \(.*farm_1"):
        train_policy(_options(path.parent, tmp_path / "run2"))


def test_targets_replace_wait_and_lead_the_stop():
    """WAIT becomes the next interval's action, and the stop lead moves STOP earlier."""
    from agrivln.actions import Action
    from agrivln.data import LabelInterval

    labels = (
        LabelInterval(Action.WAIT, 0, 400),
        LabelInterval(Action.FORWARD, 400, 1000),
        LabelInterval(Action.STOP, 1000, 2000),
    )
    times = list(range(0, 1400, 200))
    assert target_actions(labels, times) == [Action.FORWARD] * 5 + [Action.STOP] * 2
    assert target_actions(labels, times, 2)[3:] == [Action.STOP] * 4


@pytest.mark.slow
def test_closed_loop_round_adds_expert_labelled_rollouts(tiny_dataset, tmp_path):
    """With one DAgger round the policy drives each chosen episode in the world, every state it
    reached is labelled by the world's expert and saved, and training goes on over both."""
    result = train_policy(
        _options(tiny_dataset, tmp_path / "run", val=None, dagger_rounds=1, dagger_episodes=2)
    )
    assert [r.epoch for r in result.history] == [1, 2, 3, 4]
    assert result.best_epoch == 4
    data = np.load(tmp_path / "run" / "dagger" / "round-1.npz")
    assert len(data["indices"]) == 2
    frames, actions = data["frames_0"], data["actions_0"]
    assert frames.shape[1:] == (3, 18, 32) and len(frames) == len(actions) >= 1
    assert set(actions.tolist()) <= {0, 1, 2, 3}
    bearing, distance, free, visible = data["truth_0"]  # the world labels every state it reached
    assert len(bearing) == len(actions) and (distance > 0).all() and (free >= 0).all()
    assert set(visible.tolist()) <= {0.0, 1.0}


def test_the_train_command_trains_the_ablation_and_refuses_bad_weights(tiny_dataset, tmp_path):
    """``agrivln train --no-language --aux-weight 0 --rename-share 0.5`` exports a policy that
    reads no words; an auxiliary weight or rename share out of range is one sentence, exit 2."""
    from typer.testing import CliRunner

    from agrivln.cli import app

    base = ["train", "--dataset", str(tiny_dataset), "--epochs", "1", "--no-progress"]
    result = CliRunner().invoke(
        app,
        [*base, "--out", str(tmp_path / "run"), "--no-language", "--aux-weight", "0",
         "--rename-share", "0.5", "--name", "mine"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    meta = json.loads((tmp_path / "run" / "policy.json").read_text())
    assert meta["language"] is False and meta["name"] == "mine"
    assert meta["trained"]["options"]["aux_weight"] == 0.0
    for flag, value, message in (
        ("--aux-weight", "-1", "--aux-weight must be between 0 and 100"),
        ("--aux-weight", "nan", "--aux-weight must be between 0 and 100"),
        ("--rename-share", "2", "--rename-share must be between 0 and 1"),
    ):
        bad = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "bad"), flag, value])
        assert bad.exit_code == 2 and message in bad.output, bad.output
