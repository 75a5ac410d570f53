"""The world's ground truth on disk, and where ``world:`` perception finds it.

Files written by ``agrivln world generate --depth --segmentation`` (this module is their one
reader and writer):

- ``frames/frame_S'D.depth.png`` beside each frame: a 16-bit greyscale PNG, the distance in
  **millimetres** from the camera along its viewing axis (MuJoCo's depth buffer); ``0`` where
  no surface lies within 65.534 m (the sky).
- ``frames/frame_S'D.seg.png`` beside each frame: a 16-bit greyscale PNG of **object ids**
  (``0``: nothing, the sky).
- ``segmentation.json`` in the episode folder: the label table of those ids,
  ``{"format": "agrivln.segmentation/1", "objects": [{"id": 1, "name": "ground",
  "kind": "ground", "walkable": true}, ...]}``.

``world:`` estimators and segmenters find a frame's truth by the SHA-256 of its JPEG bytes in
a [`TruthStore`][]: dataset folders registered with [`add_truth_root`][] (indexed the
first time a frame is asked for), and frames the closed-loop world registers as it renders
them ([`add_truth_frame`][]).
"""

from __future__ import annotations

import hashlib
import json
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agrivln.perception._types import PerceptionError

SEGMENTATION_FORMAT = "agrivln.segmentation/1"
LABELS_FILE = "segmentation.json"
DEPTH_SUFFIX = ".depth.png"
SEGMENTATION_SUFFIX = ".seg.png"
MAX_DEPTH_MM = 65534
"""Farther than this (in mm) is written as 0 (no depth): a 16-bit PNG holds up to 65535."""


@dataclass(frozen=True)
class ObjectLabel:
    """One row of the label table: an object id, its name, its kind and whether it is walkable."""

    id: int
    name: str
    kind: str
    walkable: bool

    def to_record(self) -> dict:
        """The JSON form."""
        return {"id": self.id, "name": self.name, "kind": self.kind, "walkable": self.walkable}


def depth_png(depth_m: np.ndarray) -> bytes:
    """A depth array in metres (``NaN``/``inf`` or past 65.534 m: none) as 16-bit PNG bytes."""
    import cv2

    mm = np.nan_to_num(np.asarray(depth_m, dtype=np.float64) * 1000.0, nan=0.0, posinf=0.0)
    mm = np.where((mm > MAX_DEPTH_MM) | (mm < 0), 0, np.rint(mm)).astype(np.uint16)
    ok, buf = cv2.imencode(".png", mm)
    if not ok:
        raise RuntimeError("OpenCV could not encode a depth PNG")
    return buf.tobytes()


def read_depth_png(data: bytes, where: str = "depth image") -> np.ndarray:
    """Metres as float32 from [`depth_png`][] bytes (``NaN`` where the file holds 0).

    Raises:
        PerceptionError: when the bytes are not a 16-bit greyscale PNG.
    """
    raw = _read_png16(data, where)
    out = raw.astype(np.float32) / 1000.0
    out[raw == 0] = np.nan
    return out


def ids_png(object_ids: np.ndarray) -> bytes:
    """An array of object ids (0 for nothing) as 16-bit PNG bytes."""
    import cv2

    ok, buf = cv2.imencode(".png", np.asarray(object_ids).astype(np.uint16))
    if not ok:
        raise RuntimeError("OpenCV could not encode a segmentation PNG")
    return buf.tobytes()


def read_ids_png(data: bytes, where: str = "segmentation image") -> np.ndarray:
    """The object ids of [`ids_png`][] bytes, as int32."""
    return _read_png16(data, where).astype(np.int32)


def _read_png16(data: bytes, where: str) -> np.ndarray:
    import cv2

    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.ndim != 2 or image.dtype != np.uint16:
        raise PerceptionError(
            f"{where}: not a 16-bit greyscale PNG; write it again with "
            "'agrivln world generate --depth --segmentation'"
        )
    return image


def labels_json(objects: Sequence[ObjectLabel]) -> str:
    """The text of ``segmentation.json``."""
    body = {"format": SEGMENTATION_FORMAT, "objects": [o.to_record() for o in objects]}
    return json.dumps(body, indent=1) + "\n"


def read_labels(path: Path) -> tuple[ObjectLabel, ...]:
    """The label table of ``segmentation.json``.

    Raises:
        PerceptionError: naming the file and the field when it cannot be read.
    """
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        if data.get("format") != SEGMENTATION_FORMAT:
            raise ValueError(f"'format' is {data.get('format')!r}, not {SEGMENTATION_FORMAT!r}")
        return tuple(
            ObjectLabel(int(o["id"]), str(o["name"]), str(o["kind"]), bool(o["walkable"]))
            for o in data["objects"]
        )
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise PerceptionError(
            f"{path}: not a label table ({exc}); write it again with "
            "'agrivln world generate --segmentation'"
        ) from None


@dataclass(frozen=True)
class FrameTruth:
    """Where one frame's ground truth comes from: a reader for each part (``None``: absent)."""

    depth_m: Callable[[], np.ndarray] | None
    object_ids: Callable[[], np.ndarray] | None
    objects: Callable[[], tuple[ObjectLabel, ...]] | None
    where: str


def frame_key(image: bytes) -> str:
    """The SHA-256 of a frame's bytes: how ground truth and caches find a frame."""
    return hashlib.sha256(image).hexdigest()


class TruthStore:
    """Ground truth by frame bytes, from dataset folders and from frames rendered live.

    Args:
        live_limit: how many live frames are kept (the oldest go first).
    """

    def __init__(self, live_limit: int = 512) -> None:
        self._lock = threading.Lock()
        self._live: OrderedDict[str, FrameTruth] = OrderedDict()
        self._live_limit = live_limit
        self._roots: dict[Path, dict[str, FrameTruth] | None] = {}

    def add_root(self, root: str | Path) -> None:
        """Look for ground-truth files in the dataset (or episode) folder ``root``."""
        with self._lock:
            self._roots.setdefault(Path(root).resolve(), None)

    def add_frame(self, image: bytes, truth: FrameTruth) -> None:
        """Register the truth of a frame rendered in this process."""
        with self._lock:
            key = frame_key(image)
            self._live[key] = truth
            self._live.move_to_end(key)
            while len(self._live) > self._live_limit:
                self._live.popitem(last=False)

    def lookup(self, image: bytes) -> FrameTruth:
        """The truth of a frame.

        Raises:
            PerceptionError: when no registered source holds this frame (the message says
                how to write ground truth).
        """
        key = frame_key(image)
        with self._lock:
            if key in self._live:
                return self._live[key]
            for root in list(self._roots):
                index = self._roots[root]
                if index is None:
                    index = self._roots[root] = _index_root(root)
                if key in index:
                    return index[key]
            roots = ", ".join(str(r) for r in self._roots) or "none"
        raise PerceptionError(
            "world: perception found no ground truth for this frame (dataset folders searched: "
            f"{roots}); generate the dataset with 'agrivln world generate --depth "
            "--segmentation', or run in closed loop, or name the folder as world:DIR"
        )


def _file_reader(read: Callable[[bytes, str], np.ndarray], path: Path) -> Callable[[], np.ndarray]:
    """A reader of the image file ``path`` (read when called, errors naming the file)."""
    return lambda: read(path.read_bytes(), str(path))


def _index_root(root: Path) -> dict[str, FrameTruth]:
    index: dict[str, FrameTruth] = {}
    folders = (
        [root] if (root / "frames").is_dir() else sorted(p for p in root.iterdir() if p.is_dir())
    )
    for episode in folders:
        frames = episode / "frames"
        if not frames.is_dir():
            continue
        labels = episode / LABELS_FILE
        objects = (lambda p=labels: read_labels(p)) if labels.is_file() else None
        for frame in sorted(frames.glob("*.jpg")):
            depth = frame.with_name(frame.stem + DEPTH_SUFFIX)
            seg = frame.with_name(frame.stem + SEGMENTATION_SUFFIX)
            if not depth.is_file() and not seg.is_file():
                continue
            index[frame_key(frame.read_bytes())] = FrameTruth(
                depth_m=_file_reader(read_depth_png, depth) if depth.is_file() else None,
                object_ids=_file_reader(read_ids_png, seg) if seg.is_file() else None,
                objects=objects,
                where=str(frame),
            )
    return index


_STORE = TruthStore()


def truth_store() -> TruthStore:
    """The process's store, used by ``world:`` perception."""
    return _STORE


def add_truth_root(root: str | Path) -> None:
    """Let ``world:`` perception look for ground truth in the dataset folder ``root``."""
    _STORE.add_root(root)


def add_truth_frame(image: bytes, truth: FrameTruth) -> None:
    """Register the ground truth of a frame rendered in this process (closed loop)."""
    _STORE.add_frame(image, truth)
