"""TEA's traversability alarm: the rule, the masks, the map, the trapezoid, the second call."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from agrivln.actions import Action
from agrivln.agents import AlarmSettings, ScriptedModel, TraversabilityAlarm, alarm_fires
from agrivln.agents._methods import AgriVLNAgent
from agrivln.agents._traversability import (
    MAP_COLOURS,
    filter_masks,
    map_over_frame,
    read_classification,
    shares,
    trapezoid_mask,
)
from agrivln.models import encode_image_jpeg
from agrivln.perception import Segments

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


def _authors_ladder(width: int, height: int) -> np.ndarray:
    """The authors' ``calculate`` trapezoid, restated loop for loop (0.32 top, 0.4 bottom,
    0.1 high)."""
    ladder = np.zeros((height, width), bool)
    rows = int(height * 0.1)
    for i in range(rows):
        y = height - 1 - i
        ratio = i / max(rows - 1, 1)
        current = width * 0.4 * (1 - ratio) + width * 0.32 * ratio
        left = max(int(width / 2 - current / 2), 0)
        right = min(int(width / 2 + current / 2), width)
        ladder[y, left:right] = True
    return ladder


@pytest.mark.parametrize("size", [(640, 360), (320, 180), (160, 90), (200, 100), (97, 55)])
def test_trapezoid_is_the_authors_pixel_for_pixel(size):
    """Bottom-centre, 10% of the height, 40% wide at the bottom and 32% at the top: exactly
    the pixels of the authors' ladder at A2A's size and others."""
    m = trapezoid_mask(*size)
    assert np.array_equal(m, _authors_ladder(*size))
    rows = np.nonzero(m.any(axis=1))[0]
    assert rows.max() == size[1] - 1 and len(rows) == int(size[1] * 0.1)


def _band(y0: int, y1: int, x0: int = 0, x1: int = W) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_small_masks_and_near_duplicates_are_dropped():
    """A mask of at most 2% of the image goes; of two with IoU above 0.9 the larger stays."""
    big = _band(40, 90)
    almost = big.copy()
    almost[40, :] = False  # IoU 49/50 = 0.98 with big
    tiny = _band(0, 2, 0, 100)  # 200 px = 1.4% of 14400
    exactly = np.zeros((H, W), bool)
    exactly.flat[: int(0.02 * H * W)] = True  # 288 px: 2% exactly, not more (dropped)
    other = _band(0, 30)
    kept = filter_masks(np.stack([almost, tiny, big, other, exactly]), 0.02, 0.9)
    assert kept == [2, 3]


def test_a_mask_one_pixel_over_the_minimum_area_is_kept():
    """min_area 0.02 of 160x90 is 288 pixels: a mask of 288 goes (the authors keep only
    ``area > threshold``), one of 289 stays."""
    exact = _band(0, 2, 0, 144)  # 288 px
    over = _band(50, 52, 0, 144)
    over[52, 0] = True  # 289 px
    assert exact.sum() == 288 and over.sum() == 289
    assert filter_masks(np.stack([exact, over]), 0.02, 0.9) == [1]


def test_shares_count_the_union_of_each_label_inside_the_trapezoid():
    """The shares are the union of each label's masks inside the trapezoid; a pixel under a
    walkable and a non-walkable mask counts for both (the authors' rule); rounded to 3
    decimals."""
    ground = _band(45, 90)
    fence = _band(81, 90, 70, 90)  # a post in the middle of the bottom rows
    region = trapezoid_mask(W, H)
    trav, non = shares(np.stack([ground, fence]), [1, 0], region)
    assert non == round((region & fence).sum() / region.sum(), 3)
    assert trav == 1.0  # the ground lies under the post too
    assert alarm_fires(Action.FORWARD, non, trav, RULES)
    only_post = shares(np.stack([ground, fence]), [-1, 0], region)
    assert only_post == (0.0, non)
    assert shares(np.zeros((0, H, W), bool), [], region) == (0.0, 0.0)


def test_the_map_is_drawn_over_the_frame():
    """Walkable segments blended half and half with khaki, the others with pink (drawn last,
    so on top), unknown ones left as the frame; outlines in the same colours."""
    frame = np.zeros((H, W, 3), np.uint8)
    frame[..., 2] = 100
    ground = _band(45, 90)
    post = _band(60, 90, 70, 90)
    sky = _band(0, 20)
    out = map_over_frame(frame, np.stack([ground, post, sky]), [1, 0, -1])
    khaki = (0.5 * np.array(MAP_COLOURS[1]) + 0.5 * frame[50, 10]).astype(np.uint8)
    pink = (0.5 * np.array(MAP_COLOURS[0]) + 0.5 * khaki).astype(np.uint8)
    assert tuple(out[70, 20]) == tuple(khaki)
    assert tuple(out[75, 80]) == tuple(pink)  # inside the post, away from its outline
    assert tuple(out[10, 80]) == tuple(frame[10, 80])  # unknown: untouched
    assert tuple(out[60, 80]) == MAP_COLOURS[0]  # the post's outline


def test_classifier_answer_reading():
    """Numbers in each tag become labels; unnamed, out-of-range or doubly named are unknown;
    the authors' tags and ``segment #n`` entries read the same."""
    text = "<traversable>1, 3 and 9</traversable><non_traversable>2,3</non_traversable>"
    assert read_classification(text, 4) == [1, 0, -1, -1]
    assert read_classification("garbage", 2) == [-1, -1]
    authors = (
        "<thought_summary>soil and a fence</thought_summary>"
        "<traversable_segments>segment #1, segment #3</traversable_segments>"
        "<non-traversable_segments>segment #2</non-traversable_segments>"
    )
    assert read_classification(authors, 3) == [1, 0, 1]
    underscore = "<non_traversable_segments>2</non_traversable_segments>"
    assert read_classification(underscore, 2) == [-1, 0]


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
    agent = AgriVLNAgent(
        method="tea", llm=llm, vlm=vlm, alarm=TraversabilityAlarm(segmenter, None)
    )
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


def test_classifier_answers_are_kept_only_as_responses_are(tmp_path):
    """A classifier VLM's labels are a model's answer: the perception cache never keeps
    them (it keyed them by the model's name alone, and --no-cache did not bypass it: a run
    against another server asked its classifier nothing). Through the response cache they
    are kept per model, server, settings and seed; without it, every run asks (issue 28)."""
    from agrivln.models import CachedModel, ResponseCache, SeededModel

    seg = _HandMade([_band(40, 90), _band(0, 40)], [None, None])  # no labels: the VLM says
    seg.labels = None
    frame = encode_image_jpeg(np.full((H, W, 3), 80, np.uint8))
    answer = "<traversable>1</traversable><non_traversable>2</non_traversable>"

    class Judge(ScriptedModel):
        def __init__(self, url: str) -> None:
            super().__init__(default=answer, name="openai:j")
            self.url = url

        def cache_identity(self) -> dict:
            return {"kind": "openai", "base_url": self.url, "model": "j"}

    def run(judge):
        alarm = TraversabilityAlarm(seg, judge, RULES)
        check = asyncio.run(alarm.check(frame, Action.STOP))
        return check.record["labels"], check.fired

    for _ in range(2):  # no response cache (--no-cache): asked every time
        judge = Judge("http://a/v1")
        assert run(judge) == ([1, 0], True) and len(judge.calls) == 1
    cache = ResponseCache(tmp_path / "r.sqlite")
    counts = []
    for url, seed in (("http://a/v1", 7), ("http://a/v1", 7), ("http://b/v1", 7), ("http://a/v1", 8)):
        judge = Judge(url)
        assert run(SeededModel(CachedModel(judge, cache), seed)) == ([1, 0], True)
        counts.append(len(judge.calls))
    assert counts == [1, 0, 1, 1]  # a hit only for the same server and seed
    first_call = ScriptedModel(default="x", name="j")
    alarm = TraversabilityAlarm(seg, first_call, RULES)
    asyncio.run(alarm.check(frame, Action.FORWARD))
    images = first_call.calls[0].messages[-1].images
    assert len(images) == 3 and images[0] == frame  # the frame, then one overlay per segment


def test_the_classifier_is_told_the_robot_and_judges_it():
    """The classifier's prompt carries robot_information (the authors' dog by default, the
    user's text when given) and does not itself decide what is walkable; each overlay shows
    its segment tinted pink with a dark name box in the top left corner."""
    from agrivln.agents._traversability import SEGMENT_TINT, overlay

    seg = _HandMade([_band(40, 90), _band(0, 40)], [None, None])
    seg.labels = None
    frame = encode_image_jpeg(np.full((H, W, 3), 80, np.uint8))
    for given, expected in ((None, "A four-legged robotic dog."), ("A tractor.", "A tractor.")):
        judge = ScriptedModel(default="x", name="j")
        alarm = TraversabilityAlarm(seg, judge, RULES, robot_information=given)
        asyncio.run(alarm.check(frame, Action.FORWARD))
        messages = judge.calls[0].messages
        assert f"The robot: {expected}" in messages[-1].text
        system = messages[0].text.lower()
        assert (
            "crop" not in system and "walkable" not in system and "this particular robot" in system
        )
    shown = overlay(np.full((H, W, 3), 80, np.uint8), _band(50, 90), 1)
    tinted = (0.5 * np.array(SEGMENT_TINT) + 0.5 * 80).astype(np.uint8)
    assert tuple(shown[75, 80]) == tuple(tinted)
    assert shown[5, 5].max() < 80 and tuple(shown[30, 150]) == (80, 80, 80)


def test_world_labels_follow_the_robot_kind():
    """With the world's labels, what is walkable is the robot kind's column: soil and grass
    for the dog, not for the wheeled robot; an unknown kind is refused."""
    from agrivln.agents._traversability import world_labels

    masks = np.stack([_band(0, 30), _band(30, 60), _band(60, 90)])
    seg = Segments(
        masks,
        (True, True, False),
        ("soil", "ground", "crop"),
        "world:",
        kinds=("soil", "ground", "crop"),
    )
    assert world_labels(seg, [0, 1, 2], "dog") == [1, 1, 0]
    assert world_labels(seg, [0, 1, 2], "wheeled") == [0, 1, 0]
    with pytest.raises(ValueError, match="robot_kind='tank': choose one of dog, wheeled"):
        TraversabilityAlarm(seg_of(seg), None, robot_kind="tank")


def seg_of(segments: Segments):
    """A segmenter that gives ``segments``."""
    made = _HandMade([segments.masks[0]], [True])
    made.segment = lambda image_jpeg: segments
    return made


def test_robot_options_are_checked():
    """robot_kind takes the table's kinds; robot_information must say something and is
    refused where nothing reads it (classifier_vlm=world:)."""
    from agrivln.agents import AgentOptions

    with pytest.raises(ValueError, match="robot_kind='tank'"):
        AgentOptions.from_value({"robot_kind": "tank"})
    with pytest.raises(ValueError, match="robot_information is empty"):
        AgentOptions(robot_information="  ")
    with pytest.raises(ValueError, match="classifier_vlm=world: takes the world's labels"):
        AgentOptions.from_value({"robot_information": "A cart.", "classifier_vlm": "world:"})


def test_the_second_decision_is_asked_as_the_authors_ask_it():
    """The recheck sends the same decision prompt with the map after the frame and a
    paragraph saying what the map shows; it names neither the first answer nor what a mistake
    would be."""
    _, vlm = _run_step(OPEN, "STOP")
    second = vlm.calls[1].messages
    first = vlm.calls[0].messages
    assert second[0].text.startswith(first[0].text) and "Traversability map:" in second[0].text
    assert second[-1].text.startswith(first[-1].text)
    text = " ".join(m.text for m in second)
    assert "[STOP]" not in second[-1].text.replace(first[-1].text, "")
    assert "mistake" not in text.replace(first[0].text, "").lower()
