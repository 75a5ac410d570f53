"""The baselines that rule things out: the blind timer (given or fitted) and the expert, who
scores as the protocol scores the recording itself (replay) and walks its route (closed loop)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

from agrivln.actions import Action
from agrivln.agents import BlindAgent, EpisodeStart, ExpertAgent, fit_blind_steps, make_agent
from agrivln.data import LabelInterval, Observation, load_dataset
from agrivln.protocol import ReplaySession

LABELS = (
    LabelInterval(Action.FORWARD, 0, 2400),
    LabelInterval(Action.WAIT, 2400, 2800),
    LabelInterval(Action.LEFT_ROTATE, 2800, 3600),
    LabelInterval(Action.FORWARD, 3600, 6000),
    LabelInterval(Action.STOP, 6000, 7000),
)


def _obs(t: int, closed: bool = False) -> Observation:
    return Observation("farm_1", t, t // 200, b"", extra={"closed_loop": True} if closed else {})


def _start(agent) -> None:
    asyncio.run(agent.start(EpisodeStart("go", "farm_1", "farm", _obs(0))))


def _actions(agent, times, closed=False):
    return [asyncio.run(agent.act(_obs(t, closed))).action for t in times]


def test_blind_walks_k_steps_then_stops_and_never_looks():
    agent = make_agent("blind", options={"steps": 3})
    assert isinstance(agent, BlindAgent)
    _start(agent)
    assert _actions(agent, range(0, 1200, 200)) == [Action.FORWARD] * 3 + [Action.STOP] * 3
    assert agent.episode_record()["blind_steps"] == 3
    _start(agent)  # a new episode starts the timer again
    assert _actions(agent, [0]) == [Action.FORWARD]


def test_blind_needs_its_timer_and_only_blind_takes_one():
    with pytest.raises(ValueError, match="needs its timer: --agent-option steps=K"):
        make_agent("blind")
    with pytest.raises(ValueError, match="steps=-1: choose 0 to 1000"):
        make_agent("blind", options={"steps": -1})
    with pytest.raises(ValueError, match="applies to the method 'blind', not 'random'"):
        make_agent("random", options={"steps": 3})
    with pytest.raises(ValueError, match="applies to the method 'blind', not 'compact'"):
        make_agent("compact", options={"fit": "/tmp/x"})


def test_the_expert_answers_the_labels_in_replay_and_scores_as_the_recording():
    from agrivln.data import Episode

    episode = Episode("farm_1", "farm", "go", LABELS, 5.0, 2)
    agent = make_agent("expert", labels=LABELS)
    assert isinstance(agent, ExpertAgent)
    _start(agent)
    session = ReplaySession(episode)
    while not session.finished:
        t = session.peek_time_ms
        session.submit(asyncio.run(agent.act(_obs(t))).action)
    score = session.score()
    assert (score.outcome, score.sr, score.ne_m, score.stop_time_ms) == ("stop", 1, 0.0, 6000)
    assert all(score.judgements)  # every answer right: the one after [WAIT] over the wait
    with pytest.raises(ValueError, match="runs under 'agrivln eval'"):
        make_agent("expert")


def test_the_expert_walks_the_labelled_route_in_closed_loop_without_waiting():
    agent = ExpertAgent(labels=LABELS)
    _start(agent)
    got = _actions(agent, [200 * i for i in range(30)], closed=True)
    expected = [Action.FORWARD] * 12 + [Action.LEFT_ROTATE] * 4 + [Action.FORWARD] * 12
    assert got[:28] == expected and got[28:] == [Action.STOP] * 2


def _labels_dataset(root: Path, episodes: dict[str, list[tuple[str, float, float]]]) -> Path:
    for name, labels in episodes.items():
        folder = root / name
        folder.mkdir(parents=True)
        (folder / "info.json").write_text(json.dumps({"instruction": "go", "length": 5.2}))
        (folder / "label.json").write_text(
            json.dumps([{"action": a, "time_range": [s, e]} for a, s, e in labels])
        )
    return root


def test_the_fit_picks_the_k_with_the_best_replay_sr(tmp_path):
    # Two episodes stop at 3.0 s and one at 6.0 s, each 5.2 m long. The timer answers STOP
    # from step k on (the third STOP ends the loop) and the scan takes the first STOP at
    # c >= 2.0 s: c = 2.0 s for k = 8 to 10, else k x 0.2 s. It succeeds when
    # (T_stop - c) / T_stop x 5.2 m < 2 m: the short ones for k = 8 to 15 (c <= T_stop), the
    # long one for k = 19 to 30. Best: k = 8 (the smallest), SR 2/3.
    short = [("[FORWARD]", 0.0, 3.0), ("[STOP]", 3.0, 4.0)]
    long = [("[FORWARD]", 0.0, 6.0), ("[STOP]", 6.0, 7.0)]
    root = _labels_dataset(tmp_path / "fit", {"farm_1": short, "farm_2": short, "farm_3": long})
    fit = fit_blind_steps(root)
    assert fit.episodes == 3 and fit.protocol == "a2a"
    assert (fit.steps, fit.sr) == (8, pytest.approx(2 / 3))
    record = fit.to_record()
    assert record["steps"] == fit.steps and record["replay_sr"] == round(2 / 3, 4)
    # k itself: every other k scores at most as well
    for k in range(0, 40):
        total = 0
        for episode in load_dataset(root, require_frames=False).episodes:
            session = ReplaySession(episode)
            n = 0
            while not session.finished:
                session.submit(Action.FORWARD if n < k else Action.STOP)
                n += 1
            total += session.score().sr
        assert total / 3 <= fit.sr + 1e-9


SHORT = [("[FORWARD]", 0.0, 3.0), ("[STOP]", 3.0, 4.0)]
LONG = [("[FORWARD]", 0.0, 6.0), ("[STOP]", 6.0, 7.0)]


def test_a_kept_fit_is_reused_for_the_same_labels_and_made_again_when_they_change(tmp_path):
    """With a cache folder the fit is written once and read back (the same k, SR and record,
    the folder it was asked for); other labels, another preset, or a kept file that holds
    anything a fit could not (not JSON, k out of range, another fingerprint) fit again."""
    root = _labels_dataset(tmp_path / "fit", {"farm_1": SHORT, "farm_2": SHORT, "farm_3": LONG})
    cache = tmp_path / "fits"
    first = fit_blind_steps(root, cache=cache)
    assert not first.reused and (first.steps, first.sr) == (8, pytest.approx(2 / 3))
    (kept,) = cache.iterdir()
    again = fit_blind_steps(root, cache=cache)
    assert again.reused and again.to_record() == first.to_record()
    # The same labels in another folder: the same fit, recorded with that folder.
    elsewhere = _labels_dataset(
        tmp_path / "copy", {"farm_1": SHORT, "farm_2": SHORT, "farm_3": LONG}
    )
    moved = fit_blind_steps(elsewhere, cache=cache)
    assert moved.reused and moved.steps == 8 and moved.dataset == str(elsewhere.resolve())
    # What the file says is what a reuse returns (it is read, not fitted again) ...
    record = json.loads(kept.read_text())
    kept.write_text(json.dumps({**record, "steps": 9}))
    assert fit_blind_steps(root, cache=cache).steps == 9
    # ... while a value no fit of these labels could give is fitted again and written anew.
    for bad in ({**record, "steps": -1}, {**record, "steps": True}, {**record, "sr": 1.5},
                {**record, "sr": "0.5"}, {**record, "episodes": 2},
                {**record, "fingerprint": "0" * 64}, {**record, "key": "x"}, "[1, 2]"):  # fmt: skip
        kept.write_text(bad if isinstance(bad, str) else json.dumps(bad))
        refit = fit_blind_steps(root, cache=cache)
        assert not refit.reused and refit.steps == 8, bad
        assert json.loads(kept.read_text()) == record
    kept.write_text("not json{")
    assert not fit_blind_steps(root, cache=cache).reused
    # Changed labels (farm_2 now long): another fingerprint, so another key and a new fit.
    (root / "farm_2" / "label.json").write_text(
        json.dumps([{"action": a, "time_range": [s, e]} for a, s, e in LONG])
    )
    changed = fit_blind_steps(root, cache=cache)
    assert not changed.reused and changed.fingerprint != first.fingerprint
    assert (changed.steps, changed.sr) == (19, pytest.approx(2 / 3))  # the long ones win now
    assert len(list(cache.iterdir())) == 2
    # Another protocol preset is another setting of the replay: not reused either.
    assert not fit_blind_steps(elsewhere, "a2a-tara", cache=cache).reused
    assert fit_blind_steps(elsewhere, "a2a-tara", cache=cache).reused


def test_the_key_of_a_kept_fit_names_the_labels_every_protocol_setting_and_the_code(tmp_path):
    """An edit to the fit's code (this module, a protocol file, the actions) changes the
    digest of that code, and so the key; so does any protocol setting or fingerprint."""
    import dataclasses
    import shutil

    import agrivln
    from agrivln.agents._baselines import _fit_code_digest, blind_fit_key
    from agrivln.protocol import ProtocolConfig

    source = Path(agrivln.__file__).parent
    copy = tmp_path / "agrivln"
    shutil.copytree(
        source / "protocol", copy / "protocol", ignore=shutil.ignore_patterns("__pycache__")
    )
    (copy / "agents").mkdir()
    for name in ("agents/_baselines.py", "actions.py", "_time.py"):
        shutil.copy(source / name, copy / name)
    assert _fit_code_digest(copy) == _fit_code_digest()
    seen = {_fit_code_digest()}
    for name in ("protocol/_score.py", "agents/_baselines.py", "actions.py", "_time.py"):
        path = copy / name
        path.write_text(path.read_text() + "\n# an edit\n")
        seen.add(_fit_code_digest(copy))
    assert len(seen) == 5
    config = ProtocolConfig.preset("a2a")
    keys = {
        blind_fit_key("a" * 64, config),
        blind_fit_key("b" * 64, config),
        blind_fit_key("a" * 64, dataclasses.replace(config, success_distance_m=3.0)),
        blind_fit_key("a" * 64, ProtocolConfig.preset("a2a-tara")),
    }
    assert len(keys) == 4 and blind_fit_key("a" * 64, config) in keys


def test_a_cache_that_cannot_be_written_leaves_the_fit_standing(tmp_path):
    root = _labels_dataset(tmp_path / "fit", {"farm_1": SHORT, "farm_2": SHORT, "farm_3": LONG})
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    fit = fit_blind_steps(root, cache=blocker / "fits")
    assert (fit.steps, fit.reused) == (8, False) and blocker.read_text() == "not a folder"
