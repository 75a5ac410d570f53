"""Recording a live run: an A2A episode folder inside a run folder, and an MCAP file.

Layout of ``--record DIR``:

    DIR/dataset/<id>/info.json         the instruction (and, with world:, the world's episode)
    DIR/dataset/<id>/label.json        world: only -- the world's expert label for the route
    DIR/dataset/<id>/frames/frame_S'D.jpg   the frame of every 0.2 s step
    DIR/manifest.json, results.jsonl, episodes/<id>.json
                                       a run folder of agrivln eval's kind (agrivln view DIR)
    DIR/official/<id>/predict.json, log.json, STL.json
                                       the answers in the authors' layout (agrivln rescore)
    DIR/commands.jsonl                 every command sent, as it was sent
    DIR/live.json                      latency figures, watchdog stops, sink counts
    DIR/live.mcap                      camera images, commands, decisions (Foxglove)

So ``agrivln data check DIR/dataset`` checks the episode, ``agrivln view DIR`` shows it step
by step, and ``agrivln rescore DIR/official --dataset DIR/dataset`` scores it once a
``label.json`` is there (written at once with the ``world:`` source).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agrivln._atomic import write_atomic
from agrivln.data import EpisodeWriter, LabelInterval
from agrivln.live._commands import Command
from agrivln.live._mcap import McapRecorder

if TYPE_CHECKING:
    from agrivln.evaluation import Manifest, RunStore

__all__ = ["LiveRecorder", "RecordError"]


class RecordError(RuntimeError):
    """A record folder that cannot be used (it exists and is not empty)."""


class LiveRecorder:
    """Writes the record of one live run as it goes, and finishes it at the end; a ``with``
    block closes it.

    Args:
        root: the record folder (created; refused when it exists and is not empty).
        episode_id: the episode's id (``farm_1``, ``live_1``).
    """

    def __init__(self, root: Path, episode_id: str) -> None:
        root = Path(root)
        if root.exists() and (not root.is_dir() or any(root.iterdir())):
            raise RecordError(
                f"--record {root}: the folder exists and is not empty; every live run is "
                "recorded into a new folder: pass another one"
            )
        self.root = root
        self.episode_id = episode_id
        self.episode_dir = root / "dataset" / episode_id
        self.episode = EpisodeWriter(self.episode_dir)
        self._lock = threading.Lock()
        self._commands = (root / "commands.jsonl").open("a", encoding="utf-8")
        self.mcap = McapRecorder(root / "live.mcap")
        self.frames_written = 0

    @property
    def dataset_dir(self) -> Path:
        """The dataset folder holding the episode (``agrivln data check`` takes it)."""
        return self.root / "dataset"

    def frame(self, time_ms: int, jpeg: bytes, unix_time_s: float) -> str:
        """Write the frame of the step at ``time_ms``; returns its file name."""
        name = self.episode.write_frame(time_ms, jpeg)
        self.mcap.frame(jpeg, unix_time_s)
        self.frames_written += 1
        return name

    def command(self, command: Command) -> None:
        """Append a command to ``commands.jsonl`` and the MCAP file."""
        line = json.dumps(command.to_record(), ensure_ascii=False)
        with self._lock:
            self._commands.write(line + "\n")
            self._commands.flush()
        self.mcap.command(command)

    def decision(self, step: Mapping[str, Any], unix_time_s: float) -> None:
        """A decision step, into the MCAP file."""
        self.mcap.decision(dict(step), unix_time_s)

    def write_episode(
        self, info: Mapping[str, Any], labels: Sequence[LabelInterval] | None
    ) -> None:
        """``info.json`` (and ``label.json`` when the expert's label is known), written by the
        dataset writer every recorder of episodes uses ([`agrivln.data.EpisodeWriter`][])."""
        from agrivln.evaluation import jsonable

        self.episode.write_info(jsonable(dict(info)))
        if labels is not None:
            self.episode.write_labels(labels)

    def write_live(self, live: Mapping[str, Any]) -> None:
        """Write ``live.json`` (latency figures, watchdog stops, what each sink delivered)."""
        text = json.dumps(dict(live), indent=2, ensure_ascii=False, allow_nan=False)
        write_atomic(self.root / "live.json", text + "\n")

    def open_run(self, manifest: Manifest) -> RunStore:
        """Open the run folder (``manifest.json`` with status ``running``)."""
        from agrivln.evaluation import RunStore

        store = RunStore(self.root)
        store.open(manifest)
        return store

    def __enter__(self) -> LiveRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the command log and the MCAP file."""
        with self._lock:
            if not self._commands.closed:
                self._commands.close()
        self.mcap.close()
