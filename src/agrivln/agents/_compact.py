"""The compact agent: a small policy of agrivln's own, run with onnxruntime (no torch, no server).

A checkpoint is two files side by side: ``<name>.onnx`` (the graph) and ``<name>.json`` (its
metadata: format and version, input size, the vocabulary, whether it reads words, how it was
trained). A version-3 checkpoint is a modular network run by a controller
(`agrivln.agents._modular`: ``compact-v2``, ``compact-nolang``). A version 1 or 2 checkpoint is
an end-to-end policy (``compact-v1``, what ``agrivln train`` writes): its step function maps
``(frame, tokens, hidden)`` to
``(logits, hidden_out)``; a language-free checkpoint (``"language": false``, the
``compact-nolang`` ablation) takes no ``tokens``:

- ``frame``: float32 ``[1, 3, H, W]``, RGB in ``[0, 1]``, the camera image resized with area
  interpolation ([`frame_tensor`][]);
- ``tokens``: int64 ``[1, L]``, the instruction's word ids, left-padded with 0
  ([`encode_instruction`][]);
- ``hidden``: float32 ``[1, D]``, the recurrent state (zeros at the first step);
- ``logits``: float32 ``[1, 4]`` over [`AGENT_ACTIONS`][agrivln.actions.AGENT_ACTIONS].

Logits that are not all finite (NaN, an infinity), or whose highest value is shared by more
than one action, are no answer: the agent answers no action and says why in the step's notes,
so a broken or undecided network neither moves a robot nor scores in an evaluation.

The frame and text preprocessing here is the one ``agrivln.train`` trains with, so a policy
sees at run time exactly what it saw in training.
"""

from __future__ import annotations

import hashlib
import json
import re
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import JsonValue

from agrivln._bounded import (
    FileKindError,
    FileTooLargeError,
    JSONContentError,
    loads_checked,
    read_bytes_bounded,
)
from agrivln._limits import MAX_CHECKPOINT_BYTES, MAX_JSON_FILE_BYTES
from agrivln.actions import AGENT_ACTIONS
from agrivln.agents._base import Decision, EpisodeStart
from agrivln.agents._modular import (
    MODULAR_VERSION,
    OUTPUT_NAMES,
    Controller,
    ControllerSettings,
    Perception,
    column_bearings_deg,
    modular_problem,
    read_perception,
)
from agrivln.agents._options import AgentOptions
from agrivln.agents._record import DeclaredRecord, declared
from agrivln.data import Observation
from agrivln.models import NO_USAGE, Usage

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "READABLE_VERSIONS",
    "SHIPPED_CHECKPOINTS",
    "CompactAgent",
    "CompactCheckpointError",
    "CompactPolicy",
    "default_checkpoint",
    "encode_instruction",
    "frame_tensor",
    "instruction_tokens",
    "shipped_checkpoint",
    "undecided",
]

CHECKPOINT_FORMAT = "agrivln-compact"
"""The ``format`` of a compact checkpoint's metadata."""
CHECKPOINT_VERSION = 2
"""The metadata layout ``agrivln train`` writes; bumped when it or the graph's changes."""
READABLE_VERSIONS = (1, 2, MODULAR_VERSION)
"""Versions this runtime reads: 1 (compact-v1), 2 (adds ``language``; no ``tokens`` input
when it is false), 3 (a modular network and its controller: `agrivln.agents._modular`)."""
PAD, UNK = "<pad>", "<unk>"
"""The two reserved words: id 0 pads, id 1 stands for a word outside the vocabulary."""
SHIPPED_CHECKPOINTS: dict[str, str] = {
    "compact-v1": "the first compact policy, end to end (one goal per layout)",
    "compact-v2": "run by default by compact; modular: a network that finds the landmark the words name, how far it is and "
    "what ahead is solid, and a controller that acts on it",
    "compact-nolang": "run by default by compact-nolang: compact-v2's network and controller, its "
    "words part trained on blank instructions",
}
"""The checkpoints shipped as package data, by name; ``--agent-option checkpoint=NAME``
takes a name as well as a path."""
_WORD = re.compile(r"[a-z]+")


class CompactCheckpointError(ValueError):
    """A compact checkpoint that cannot be used: missing, of another version, malformed."""


def instruction_tokens(text: str) -> list[str]:
    """The instruction as lower-case words (letters only), the unit of the vocabulary."""
    return _WORD.findall(text.lower())


def word_offsets(text: str) -> list[tuple[int, int]]:
    """Where each of `instruction_words` lies in ``text``: ``(start, end)`` character
    offsets (empty when lower-casing changes the text's length, so offsets would not match)."""
    lower = text.lower()
    if len(lower) != len(text):
        return []
    return [m.span() for m in _WORD.finditer(lower)]


def encode_instruction(text: str, vocab: Mapping[str, int], max_tokens: int) -> np.ndarray:
    """Word ids of ``text``, int64 ``[max_tokens]``: the first words, left-padded with 0.

    Left padding puts the last real word at the end, so a recurrent text encoder ends on it.
    """
    unk = vocab[UNK]
    ids = [vocab.get(w, unk) for w in instruction_tokens(text)][:max_tokens]
    out = np.zeros(max_tokens, dtype=np.int64)
    if ids:
        out[max_tokens - len(ids) :] = ids
    return out


def frame_tensor(image: bytes | np.ndarray, width: int, height: int) -> np.ndarray:
    """A frame as float32 ``[3, height, width]`` RGB in ``[0, 1]``.

    Args:
        image: JPEG (or PNG) bytes, or an RGB ``uint8`` array ``[h, w, 3]``.
        width: the policy's input width.
        height: the policy's input height.

    Raises:
        ValueError: bytes that do not decode as an image.
    """
    import cv2

    if isinstance(image, bytes | bytearray | memoryview):
        data = np.frombuffer(bytes(image), dtype=np.uint8)
        bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if bgr is None:
            raise ValueError("the frame is not a decodable image")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    else:
        rgb = np.asarray(image, dtype=np.uint8)
    if rgb.shape[1] != width or rgb.shape[0] != height:
        rgb = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32) / 255.0


def default_checkpoint(method: str = "compact") -> str:
    """The shipped checkpoint ``method`` runs when no ``checkpoint`` agent option is given:
    its entry's [`MethodInfo.checkpoint`][agrivln.agents.MethodInfo] in the method table, the
    one home of that choice.

    Raises:
        ValueError: for a method whose entry names no checkpoint (not a compact method).
    """
    from agrivln.agents._registry import METHOD_TABLE  # the table imports this module

    defaults = {m.name: m.checkpoint for m in METHOD_TABLE if m.checkpoint is not None}
    if method not in defaults:
        raise ValueError(f"CompactAgent runs {', '.join(defaults)}, not {method!r}")
    return defaults[method]


def shipped_checkpoint(name: str | None = None) -> Path:
    """The ONNX file of a checkpoint shipped with agrivln (package data), by name
    (`SHIPPED_CHECKPOINTS`); ``None``: the one ``--method compact`` runs
    (`default_checkpoint`).

    Raises:
        CompactCheckpointError: for a name that is not shipped.
    """
    if name is None:
        name = default_checkpoint()
    if name not in SHIPPED_CHECKPOINTS:
        raise CompactCheckpointError(
            f"no shipped compact checkpoint {name!r}; shipped: {', '.join(SHIPPED_CHECKPOINTS)}"
        )
    return Path(str(resources.files("agrivln.agents") / "checkpoints" / f"{name}.onnx"))


def checkpoint_path(spec: str | Path | None, method: str = "compact") -> Path:
    """The ``.onnx`` a ``checkpoint`` option names: a shipped name, a path, or ``None`` for
    ``method``'s default (`default_checkpoint`)."""
    if spec is None:
        return shipped_checkpoint(default_checkpoint(method))
    if isinstance(spec, str) and spec in SHIPPED_CHECKPOINTS:
        return shipped_checkpoint(spec)
    return Path(spec)


@dataclass(frozen=True)
class CompactPolicy:
    """A loaded compact checkpoint: its metadata and an onnxruntime session on one thread.

    Use [`load`][]; one policy serves every episode (``run`` is thread-safe).

    Attributes:
        path: the ONNX file.
        metadata: the JSON metadata, as read.
        vocab: word -> id.
        sha256: SHA-256 of the ONNX file.
    """

    path: Path
    metadata: Mapping[str, Any]
    vocab: Mapping[str, int]
    sha256: str
    _session: Any

    @property
    def width(self) -> int:
        """Input frame width."""
        return int(self.metadata["input"]["width"])

    @property
    def height(self) -> int:
        """Input frame height."""
        return int(self.metadata["input"]["height"])

    @property
    def max_tokens(self) -> int:
        """Instruction length the graph takes."""
        return int(self.metadata["input"]["max_tokens"])

    @property
    def hidden_size(self) -> int:
        """Size of the recurrent state (0 for a modular network, which keeps none)."""
        return 0 if self.modular else int(self.metadata["hidden_size"])

    @property
    def modular(self) -> bool:
        """Whether this is a modular network run by a controller (version 3), not a policy."""
        return self.metadata.get("version") == MODULAR_VERSION

    def controller(self) -> Controller:
        """A fresh controller for a modular network, with the checkpoint's settings."""
        m = self.metadata
        return Controller(
            ControllerSettings.from_record(m.get("controller", {})),
            column_bearings_deg(int(m["columns"]), float(m["hfov_deg"])),
            [int(k) for k in m["sector_turns"]],
        )

    @property
    def language(self) -> bool:
        """Whether the policy reads the instruction (version 1 always does)."""
        return bool(self.metadata.get("language", True))

    @classmethod
    def load(cls, path: str | Path | None = None) -> CompactPolicy:
        """Load ``path`` (an ``.onnx`` file with its ``.json`` beside it, or the name of a
        shipped checkpoint); ``None``: the one ``--method compact`` runs. Loaded policies are
        cached by path and file contents.

        Raises:
            CompactCheckpointError: a missing file, another format or version, bad metadata.
        """
        onnx_path = checkpoint_path(path)
        if onnx_path.suffix == ".json":
            onnx_path = onnx_path.with_suffix(".onnx")
        try:
            data = read_bytes_bounded(onnx_path, MAX_CHECKPOINT_BYTES, what="compact checkpoint")
        except FileNotFoundError:
            raise CompactCheckpointError(
                f"compact checkpoint {onnx_path}: no such file (give the .onnx written by "
                "'agrivln train', e.g. --agent-option checkpoint=RUN/policy.onnx)"
            ) from None
        except (FileKindError, FileTooLargeError) as exc:
            raise CompactCheckpointError(str(exc)) from None
        except OSError as exc:
            raise CompactCheckpointError(
                f"compact checkpoint {onnx_path}: cannot be read ({exc.strerror or exc})"
            ) from None
        digest = hashlib.sha256(data).hexdigest()
        meta_path = onnx_path.with_suffix(".json")
        key = (str(onnx_path.resolve()), digest, _mtime_ns(meta_path))
        with _LOCK:
            cached = _CACHE.get(key)
            if cached is not None:
                return cached
        metadata = read_metadata(meta_path)
        vocab = {word: i for i, word in enumerate(metadata["vocab"])}
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        try:
            session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise CompactCheckpointError(
                f"compact checkpoint {onnx_path}: onnxruntime cannot load it ({exc})"
            ) from None
        names = sorted(i.name for i in session.get_inputs())
        language = metadata.get("language", True)
        if metadata.get("version") == MODULAR_VERSION:
            expected = ["frame", "tokens"] if language else ["frame"]
        else:
            expected = ["frame", "hidden", "tokens"] if language else ["frame", "hidden"]
        if names != expected:
            raise CompactCheckpointError(
                f"compact checkpoint {onnx_path}: graph inputs are {names}, but its metadata "
                f"('language': {language}) says {', '.join(expected)} "
                "(export it with 'agrivln train')"
            )
        policy = cls(onnx_path, metadata, vocab, digest, session)
        with _LOCK:
            _CACHE[key] = policy
        return policy

    def perceive(self, frame: np.ndarray, tokens: np.ndarray) -> Perception | str:
        """A modular network's outputs for one frame, checked (`read_perception`), or why
        they are no answer.

        Args:
            frame: float32 ``[3, H, W]`` from [`frame_tensor`][].
            tokens: int64 ``[1, L]`` from [`encode`][] (not fed to a language-free network).
        """
        feed = {"frame": frame[None].astype(np.float32, copy=False)}
        if self.language:
            feed["tokens"] = tokens
        outputs = self._session.run(list(OUTPUT_NAMES), feed)
        m = self.metadata
        return read_perception(
            outputs, int(m["columns"]), len(m["sector_turns"]), int(m["free_limit"]),
            len(m["kinds"]), len(m["colours"]),
        )  # fmt: skip

    def initial_state(self) -> np.ndarray:
        """The recurrent state before the first step."""
        return np.zeros((1, self.hidden_size), dtype=np.float32)

    def encode(self, instruction: str) -> np.ndarray:
        """The instruction's token ids, int64 ``[1, max_tokens]``."""
        return encode_instruction(instruction, self.vocab, self.max_tokens)[None, :]

    def step(
        self, frame: np.ndarray, tokens: np.ndarray, hidden: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """One decision: ``(probabilities [4], new hidden state [1, D])``.

        The probabilities are all NaN when the network's logits are not all finite (a NaN or
        an infinity in them): such an output says nothing (`undecided` reads it).

        Args:
            frame: float32 ``[3, H, W]`` from [`frame_tensor`][].
            tokens: int64 ``[1, L]`` from [`encode`][].
            hidden: float32 ``[1, D]``.
        """
        feed = {"frame": frame[None].astype(np.float32, copy=False), "hidden": hidden}
        if self.language:
            feed["tokens"] = tokens
        logits, new_hidden = self._session.run(["logits", "hidden_out"], feed)
        z = np.asarray(logits, dtype=np.float64).reshape(-1)
        if z.shape != (len(AGENT_ACTIONS),) or not np.isfinite(z).all():
            return np.full(len(AGENT_ACTIONS), np.nan), new_hidden
        p = np.exp(z - z.max())
        return p / p.sum(), new_hidden


def undecided(probabilities: np.ndarray) -> str | None:
    """Why a policy's probabilities are no answer, or ``None`` when they name one action.

    No answer: a value that is not finite (the network gave NaN or an infinity), or a highest
    probability shared by two or more actions (all-equal logits: the network cannot decide).
    """
    p = np.asarray(probabilities, dtype=np.float64)
    if p.shape != (len(AGENT_ACTIONS),) or not np.isfinite(p).all():
        return "the policy's output is not finite (NaN or an infinity): no answer"
    if np.count_nonzero(p == p.max()) > 1:
        return "the policy's highest probability is shared by several actions: no answer"
    return None


_LOCK = threading.Lock()
_CACHE: dict[tuple[str, str, int], CompactPolicy] = {}


def _mtime_ns(path: Path) -> int:
    try:
        return path.stat().st_mtime_ns
    except OSError:
        return -1


def read_metadata(path: Path) -> dict[str, Any]:
    """Read and check a checkpoint's JSON metadata.

    Raises:
        CompactCheckpointError: naming the file and the field at fault.
    """
    try:
        raw = read_bytes_bounded(path, MAX_JSON_FILE_BYTES, what="compact checkpoint metadata")
        metadata = loads_checked(raw.decode("utf-8"))
    except FileNotFoundError:
        raise CompactCheckpointError(
            f"compact checkpoint metadata {path}: no such file (the .json written beside the "
            ".onnx by 'agrivln train' must stay next to it)"
        ) from None
    except (FileKindError, FileTooLargeError) as exc:
        raise CompactCheckpointError(str(exc)) from None
    except OSError as exc:
        raise CompactCheckpointError(
            f"compact checkpoint metadata {path}: cannot be read ({exc.strerror or exc})"
        ) from None
    except (ValueError, JSONContentError) as exc:
        raise CompactCheckpointError(
            f"compact checkpoint metadata {path}: not JSON ({exc})"
        ) from None
    if not isinstance(metadata, dict) or metadata.get("format") != CHECKPOINT_FORMAT:
        raise CompactCheckpointError(
            f"compact checkpoint metadata {path}: 'format' is not {CHECKPOINT_FORMAT!r}"
        )
    version = metadata.get("version")
    if version not in READABLE_VERSIONS:
        raise CompactCheckpointError(
            f"compact checkpoint metadata {path}: version {version!r}, but this agrivln reads "
            f"versions {', '.join(map(str, READABLE_VERSIONS))}; train it again with this "
            "agrivln ('agrivln train')"
        )
    if not isinstance(metadata.get("language", True), bool):
        raise CompactCheckpointError(
            f"compact checkpoint metadata {path}: 'language' must be true or false"
        )
    try:
        vocab = metadata["vocab"]
        if not (isinstance(vocab, list) and vocab[:2] == [PAD, UNK]):
            raise CompactCheckpointError(
                f"compact checkpoint metadata {path}: 'vocab' must be a list starting with "
                f"{PAD!r}, {UNK!r}"
            )
        size = metadata["input"]
        int(size["width"]), int(size["height"]), int(size["max_tokens"])
        if version != MODULAR_VERSION:
            int(metadata["hidden_size"])
        actions = metadata["actions"]
    except (KeyError, TypeError, ValueError) as exc:
        raise CompactCheckpointError(
            f"compact checkpoint metadata {path}: missing or bad field {exc}"
        ) from None
    if version == MODULAR_VERSION and (problem := modular_problem(metadata)) is not None:
        raise CompactCheckpointError(f"compact checkpoint metadata {path}: {problem}")
    if list(actions) != [a.value for a in AGENT_ACTIONS]:
        raise CompactCheckpointError(
            f"compact checkpoint metadata {path}: 'actions' is {actions}, expected "
            f"{[a.value for a in AGENT_ACTIONS]}"
        )
    return metadata


class CompactRecord(DeclaredRecord):
    """What the compact agent writes in its episode record's ``agent`` section."""

    method: str
    models: dict[str, str | None]
    options: dict[str, JsonValue]
    subtask_list: None
    """No Subtask List."""
    checkpoint: dict[str, JsonValue]
    """The policy: its path, SHA-256, version, name and how it was trained."""
    steps: int
    """Steps answered."""


class CompactAgent:
    """The ``compact`` and ``compact-nolang`` methods: a trained policy, one onnxruntime call
    per step.

    The instruction is encoded at [`start`][] (a language-free policy never reads it); each
    [`act`][] decodes the frame, runs the step function and answers the most probable action.
    The step's ``raw_text`` holds the four action probabilities as JSON
    (``{"[FORWARD]": 0.91, ...}``), so the run record keeps them. An output that names no
    action (`undecided`: not finite, or a tie at the top) is no answer: no action, the reason
    in the step's notes, ``null`` for a probability that is not a number.

    Args:
        checkpoint: the ``.onnx`` file or a shipped name; ``None`` uses ``options.checkpoint``,
            then the method's shipped one (`default_checkpoint`: its table entry's).
        options: agent options (``checkpoint``).
        method: ``compact`` or ``compact-nolang``.
        language_free: refuse a policy that reads words (``compact-nolang``'s table entry
            sets it: the language-free ablation).

    Raises:
        CompactCheckpointError: a checkpoint that cannot be used, or one that reads words
            given to ``compact-nolang``.
    """

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        options: AgentOptions | None = None,
        method: str = "compact",
        language_free: bool = False,
    ):
        default_checkpoint(method)  # refuses a method that is not a compact one
        self.method = method
        self.options = options or AgentOptions()
        spec = checkpoint if checkpoint is not None else self.options.checkpoint
        self.policy = CompactPolicy.load(checkpoint_path(spec, method))
        if language_free and self.policy.language:
            raise CompactCheckpointError(
                f"compact checkpoint {self.policy.path} reads the instruction, but "
                "compact-nolang is the language-free ablation: give it a policy trained with "
                "'agrivln train --no-language', or run this one with --method compact"
            )
        self.instruction: str | None = None
        self.steps_taken = 0
        self._tokens: np.ndarray | None = None
        self._hidden = self.policy.initial_state()
        self._controller = self.policy.controller() if self.policy.modular else None

    @property
    def start_usage(self) -> Usage:
        """No model is called: ``NO_USAGE``."""
        return NO_USAGE

    @property
    def subtask_list(self) -> None:
        """The compact agent keeps no Subtask List."""
        return None

    @property
    def prompt_hashes(self) -> dict[str, str]:
        """No prompt templates: empty."""
        return {}

    async def start(self, episode_start: EpisodeStart) -> None:
        """Encode the instruction and clear the recurrent state."""
        self.instruction = episode_start.instruction
        self._tokens = self.policy.encode(episode_start.instruction)
        self._hidden = self.policy.initial_state()
        if self._controller is not None:
            self._controller.reset()
        self.steps_taken = 0

    async def act(self, observation: Observation) -> Decision:
        """The most probable action for this frame; an undecodable frame gives no action."""
        if self._tokens is None:
            raise RuntimeError("CompactAgent.act called before start(episode_start)")
        self.steps_taken += 1
        try:
            frame = frame_tensor(observation.image_jpeg, self.policy.width, self.policy.height)
        except ValueError as exc:
            return Decision(action=None, notes=(f"frame at {observation.time_ms} ms: {exc}",))
        if self._controller is not None:
            return self._act_modular(frame, observation.time_ms)
        probs, self._hidden = self.policy.step(frame, self._tokens, self._hidden)
        table = {
            a.value: round(float(p), 4) if np.isfinite(p) else None
            for a, p in zip(AGENT_ACTIONS, probs, strict=True)
        }
        problem = undecided(probs)
        if problem is not None:
            return Decision(
                action=None,
                raw_text=json.dumps(table),
                usage=NO_USAGE,
                notes=(f"step at {observation.time_ms} ms: {problem}",),
                extra={"probabilities": table},
            )
        best = int(np.argmax(probs))
        return Decision(
            action=AGENT_ACTIONS[best],
            thought=f"p={table[AGENT_ACTIONS[best].value]:.3f}",
            raw_text=json.dumps(table),
            usage=NO_USAGE,
            extra={"probabilities": table},
        )

    def _act_modular(self, frame: np.ndarray, time_ms: int) -> Decision:
        """The controller's action on the network's checked outputs; outputs that fail the
        check are no answer (no action, the reason in the notes)."""
        assert self._controller is not None and self._tokens is not None
        seen = self.policy.perceive(frame, self._tokens)
        if isinstance(seen, str):
            return Decision(
                action=None, usage=NO_USAGE, notes=(f"step at {time_ms} ms: {seen}: no answer",)
            )
        action, why = self._controller.decide(seen)
        table = {
            "goal": [round(float(v), 3) for v in seen.goal],
            "distance_m": [round(float(v), 2) for v in seen.distance_m],
            "free_steps": [round(float(v), 2) for v in seen.free_steps],
            "words_name": f"{self.policy.metadata['colours'][int(np.argmax(seen.words_colour))]} "
            f"{self.policy.metadata['kinds'][int(np.argmax(seen.words_kind))]}",
        }
        return Decision(
            action=action, thought=why, raw_text=json.dumps(table), usage=NO_USAGE,
            extra={"perception": table},
        )  # fmt: skip

    def episode_record(self) -> dict[str, Any]:
        """The method, its checkpoint (path, SHA-256, version, how it was trained), the steps."""
        meta = self.policy.metadata
        record = {
            "method": self.method,
            "models": {"llm": None, "vlm": None},
            "options": self.options.to_record(),
            "subtask_list": None,
            "checkpoint": {
                "path": str(self.policy.path),
                "sha256": self.policy.sha256,
                "version": meta.get("version"),
                "name": meta.get("name"),
                "language": self.policy.language,
                "trained": meta.get("trained"),
            },
            "steps": self.steps_taken,
        }
        return declared(CompactRecord, record)
