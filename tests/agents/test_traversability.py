"""TEA's traversability alarm: the rule, the masks, the map, the trapezoid, the second call."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from agrivln.actions import Action
from agrivln.agents import AlarmSettings, ScriptedModel, TraversabilityAlarm, alarm_fires
from agrivln.agents._methods import TEAAgent
from agrivln.agents._traversability import (
    filter_masks,
    read_classification,
    shares,
    trapezoid_mask,
    traversability_map,
)
from agrivln.models import encode_image_jpeg
from agrivln.perception import PerceptionCache, Segments

W, H = 160, 90
RULES = AlarmSettings()


@pytest.mark.parametrize(
    ("action", "non", "trav", "fires"),
    [
        (Action.FORWARD, 0.11, 0.0, True),
        (Action.FORWARD, 0.10, 0.9, False),
        (Action.FORWARD, 0.0, 1.0, False),
        (Action.STOP, 0.05, 0.6, True),
        (Action.STOP, 0.05, 0.5, False),
        (Action.STOP, 0.10, 0.9, False),
        (Action.STOP, 0.5, 0.5, False),
        (Action.LEFT_ROTATE, 1.0, 0.0, False),
        (Action.RIGHT_ROTATE, 0.0, 1.0, False),
        (None, 1.0, 0.0, False),
    ],
)
def test_alarm_rule(action, non, trav, fires):
    """FORWARD fires above 0.1 non-traversable; STOP fires under 0.1 non-traversable with more
    than 0.5 traversable; rotations and unread answers never fire."""
    assert alarm_fires(action, non, trav, RULES) is fires


def test_thresholds_are_settings():
    """Each threshold moves the rule."""
    loose = AlarmSettings(forward_non_traversable=0.5, stop_traversable=0.2)
    assert not alarm_fires(Action.FORWARD, 0.3, 0.0, loose)
    assert alarm_fires(Action.STOP, 0.0, 0.3, loose)


def test_trapezoid_geometry():
    """Bottom-centre, 10% of the height, 40% wide at the bottom and 32% at the top."""
    m = trapezoid_mask(200, 100)
    rows = np.nonzero(m.any(axis=1))[0]
    assert rows.min() == 90 and rows.max() == 99
    assert abs(m[99].sum() - 80) <= 1 and abs(m[90].sum() - 64) <= 1
    cols = np.nonzero(m[99])[0]
    assert abs((cols.min() + cols.max()) / 2 - 99.5) <= 0.5


def _band(y0: int, y1: int, x0: int = 0, x1: int = W) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_small_masks_and_near_duplicates_are_dropped():
    """A mask under 2% of the image goes; of two with IoU above 0.9 the larger stays."""
    big = _band(40, 90)
    almost = big.copy()
    almost[40, :] = False  # IoU 49/50 = 0.98 with big
    tiny = _band(0, 2, 0, 100)  # 200 px = 1.4% of 14400
    other = _band(0, 30)
    kept = filter_masks(np.stack([almost, tiny, big, other]), 0.02, 0.9)
    assert kept == [2, 3]


def test_map_and_shares_on_hand_made_masks():
    """The map takes each kept mask's label (the smaller drawn over the larger); the shares are
    counted inside the trapezoid only."""
    ground = _band(45, 90)
    fence = _band(81, 90, 70, 90)  # a post in the middle of the bottom rows
    tmap = traversability_map(np.stack([ground, fence]), [1, 0])
    assert tmap[0, 0] == -1 and tmap[60, 10] == 1 and tmap[85, 80] == 0
    trav, non = shares(tmap, trapezoid_mask(W, H))
    region = trapezoid_mask(W, H)
    assert non == pytest.approx((region & fence).sum() / region.sum())
    assert trav == pytest.approx(1 - non)
    assert alarm_fires(Action.FORWARD, non, trav, RULES)


def test_classifier_answer_reading():
    """Numbers in each tag become labels; unnamed, out-of-range or doubly named are unknown."""
    text = "<traversable>1, 3 and 9</traversable><non_traversable>2,3</non_traversable>"
    assert read_classification(text, 4) == [1, 0, -1, -1]
    assert read_classification("garbage", 2) == [-1, -1]


class _HandMade:
    """A segmenter giving hand-made labelled masks (the Segmenter interface; the alarm's rule
    and the agent's second call are what is checked)."""

    def __init__(self, masks, labels):
        self.name = "handmade:"
        self.masks = np.stack(masks)
        self.labels = tuple(labels)
        self.calls = 0

    def segment(self, image_jpeg):
        self.calls += 1
        return Segments(self.masks, self.labels, (), self.name)


STL = (
    '<thought>t</thought><subtask_list>[{"step": 1, "subtask": "Walk to the shed", '
    '"start_condition": "always", "end_condition": "The shed is reached"}]</subtask_list>'
)


def _reply(action: str) -> str:
    return f"<thought>x</thought><action>[{action}]</action><state>Subtask NO.1 keeps state of pending</state>"


def _run_step(segmenter, first: str, second: str = "LEFT ROTATE"):
    vlm = ScriptedModel([_reply(first), _reply(second)], name="vlm")
    llm = ScriptedModel(default=STL, name="llm")
    agent = TEAAgent(llm=llm, vlm=vlm, alarm=TraversabilityAlarm(segmenter, None))
    frame = encode_image_jpeg(np.full((H, W, 3), 120, np.uint8))

    async def go():
        from agrivln.agents import EpisodeStart
        from agrivln.data import Observation

        first = Observation("farm_1", 0, 0, frame)
        await agent.start(EpisodeStart("Walk to the shed.", "farm_1", "farm", first))
        return await agent.act(first)

    return asyncio.run(go()), vlm


OBSTACLE = _HandMade([_band(40, 90), _band(78, 90, 60, 100)], [True, False])
OPEN = _HandMade([_band(40, 90)], [True])


@pytest.mark.parametrize(
    ("segmenter", "first", "asks_again"),
    [
        (OBSTACLE, "FORWARD", True),
        (OPEN, "FORWARD", False),
        (OPEN, "STOP", True),
        (OBSTACLE, "STOP", False),
        (OBSTACLE, "LEFT ROTATE", False),
        (OPEN, "RIGHT ROTATE", False),
    ],
)
def test_the_second_call_happens_exactly_when_the_rule_says(segmenter, first, asks_again):
    """One decision call, plus a second (whose answer replaces the first) only on alarm; the
    step record keeps both answers and the map; rotations never even segment."""
    before = segmenter.calls
    decision, vlm = _run_step(segmenter, first)
    assert len(vlm.calls) == (2 if asks_again else 1)
    record = decision.extra["traversability"]
    assert record["alarm"] is asks_again
    if asks_again:
        assert decision.action is Action.LEFT_ROTATE
        assert record["first_answer"]["action"] == f"[{first}]"
        assert record["second_answer"]["action"] == "[LEFT ROTATE]"
        assert record["map_png_base64"]
        assert decision.usage.calls == 2 and "recheck" in decision.extra["calls"]
        assert vlm.calls[1].messages[-1].images[-1][:4] == b"\x89PNG"  # the map after the frame
    else:
        assert decision.action.value == f"[{first}]" and decision.usage.calls == 1
    rotation = first.endswith("ROTATE")
    assert segmenter.calls == before + (0 if rotation else 1)
    assert record["checked"] is (not rotation)


def test_classification_is_cached_per_frame(tmp_path):
    """A classifier VLM labels the numbered overlays once per frame; a re-run hits the cache."""
    seg = _HandMade([_band(40, 90), _band(0, 40)], [None, None])  # no labels: the VLM says
    seg.labels = None
    cache = PerceptionCache(tmp_path / "p.sqlite")
    frame = encode_image_jpeg(np.full((H, W, 3), 80, np.uint8))
    answers = []
    for _ in range(2):
        judge = ScriptedModel(
            default="<traversable>1</traversable><non_traversable>2</non_traversable>", name="j"
        )
        alarm = TraversabilityAlarm(seg, judge, RULES, cache)
        check = asyncio.run(alarm.check(frame, Action.STOP))
        answers.append((len(judge.calls), check.record["labels"], check.fired))
    assert answers[0] == (1, [1, 0], True)
    assert answers[1] == (0, [1, 0], True)
    first_call = ScriptedModel(default="x", name="j")
    alarm = TraversabilityAlarm(seg, first_call, RULES, None)
    asyncio.run(alarm.check(frame, Action.FORWARD))
    images = first_call.calls[0].messages[-1].images
    assert len(images) == 3 and images[0] == frame  # the frame, then one overlay per segment
