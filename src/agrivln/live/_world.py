"""``world:SCENE[:SEED]``: the synthetic world as the robot.

The robot starts where the world's expert starts (episode ``<SCENE>_1`` of a dataset generated
with ``agrivln world generate --seed SEED``), its camera is rendered by MuJoCo in a thread,
and the commands the loop sends move it: it integrates the last command's linear and angular
speed over real time, and a move that would overlap a solid or leave the area is not taken
(counted as a collision), as in [`agrivln.world.WorldEnv`][].
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

from agrivln.live._commands import Command
from agrivln.live._sinks import SinkReport
from agrivln.live._sources import LatestFrame, SourceError
from agrivln.world import DEFAULT_CONSTANTS, EpisodePlan, WorldConstants, blocked, plan_episode

__all__ = ["WorldRobot", "parse_world_source"]

Pose = tuple[float, float, float]


def parse_world_source(text: str) -> tuple[str, int]:
    """``world:farm`` -> ``("farm", 0)``; ``world:farm:7`` -> ``("farm", 7)``.

    Raises:
        SourceError: for an unknown scene or a seed that is not a whole number.
    """
    from agrivln.data import SCENES

    parts = text.split(":")
    if parts[0] != "world" or len(parts) not in (2, 3) or not parts[1]:
        raise SourceError(f"--source {text!r}: write world:SCENE or world:SCENE:SEED")
    scene = parts[1].lower()
    if scene not in SCENES:
        raise SourceError(
            f"--source {text!r}: unknown scene {scene!r}; use one of {', '.join(SCENES)}"
        )
    try:
        seed = int(parts[2]) if len(parts) == 3 else 0
    except ValueError:
        raise SourceError(
            f"--source {text!r}: the seed {parts[2]!r} is not a whole number"
        ) from None
    return scene, seed


class WorldRobot:
    """The synthetic world as robot: a frame source and a command sink at once.

    Args:
        scene: the scene kind.
        seed: the dataset seed; the robot drives episode ``<scene>_1`` of that dataset.
        size: frame ``(width, height)``.
        fps: frames rendered per second at most (rendering on a CPU takes about 0.1 s).
        constants: the world's motion and camera constants.
    """

    name = "world"

    def __init__(
        self,
        scene: str,
        seed: int = 0,
        *,
        size: tuple[int, int] = (640, 360),
        fps: float = 10.0,
        constants: WorldConstants = DEFAULT_CONSTANTS,
    ) -> None:
        self.plan: EpisodePlan = plan_episode(scene, 1, seed, constants=constants)
        self.description = f"world:{scene}:{seed}"
        self.size = size
        self.constants = constants
        self.frames = LatestFrame()
        self.collisions = 0
        self._period_s = 1.0 / fps if fps > 0 else 0.0
        self._lock = threading.Lock()
        self._pose: Pose = tuple(self.plan.route.start)  # type: ignore[assignment]
        self._velocity = (0.0, 0.0)
        self._moved_at = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._commands = 0

    # ------------------------------------------------------------------ motion
    @property
    def pose(self) -> Pose:
        """Where the robot is now ``(x, y, yaw_rad)``."""
        with self._lock:
            self._advance(time.monotonic())
            return self._pose

    def _advance(self, now: float) -> None:
        """Move by the current velocity from the last update to ``now`` (lock held)."""
        dt = max(0.0, now - self._moved_at)
        self._moved_at = now
        linear, angular = self._velocity
        if dt == 0.0 or (linear == 0.0 and angular == 0.0):
            return
        x, y, yaw = self._pose
        # Small sub-steps so that a collision stops the robot where it touches.
        steps = max(1, math.ceil(dt / 0.02))
        h = dt / steps
        r = self.constants.robot_radius_m
        for _ in range(steps):
            nx, ny = x + linear * h * math.cos(yaw), y + linear * h * math.sin(yaw)
            if linear != 0.0 and blocked(self.plan.layout, nx, ny, r):
                self.collisions += 1
                linear = 0.0
                self._velocity = (0.0, angular)
            else:
                x, y = nx, ny
            yaw = math.atan2(math.sin(yaw + angular * h), math.cos(yaw + angular * h))
        self._pose = (x, y, yaw)

    def send(self, command: Command) -> None:
        """Take a command: from now on the robot moves at its speeds."""
        with self._lock:
            self._advance(time.monotonic())
            self._velocity = (command.linear_m_s, command.angular_rad_s)
            self._commands += 1

    def flush(self, timeout_s: float) -> bool:
        """Nothing is ever pending: a command moves the robot when it is sent."""
        return True

    def report(self) -> SinkReport:
        """Every command reached the robot (it is in this process): not checked."""
        with self._lock:
            n = self._commands
        return SinkReport(self.name, n, n, 0, 0, n, 0, True, checked=False)

    # ------------------------------------------------------------------ camera
    @property
    def ended(self) -> bool:
        """The world never ends by itself (the renderer failing is reported by [`start`][])."""
        return self._error is not None

    @property
    def error(self) -> str | None:
        """Why the world's camera stopped (its renderer failed), else ``None``."""
        if self._error is None:
            return None
        return f"--source {self.description}: the world's renderer failed ({self._error})"

    def start(self) -> None:
        """Start the camera thread; wait for its first frame.

        Raises:
            SourceError: when the renderer cannot start (MuJoCo, ``MUJOCO_GL``).
        """
        self._thread = threading.Thread(target=self._run, name="agrivln-live-world", daemon=True)
        self._thread.start()
        self._ready.wait(timeout=120.0)
        if self._error is not None:
            raise SourceError(
                f"--source {self.description}: the world's renderer failed ({self._error}); "
                "set MUJOCO_GL=egl (offscreen) before starting"
            ) from self._error

    def _run(self) -> None:
        try:
            from agrivln.world import SceneRenderer

            renderer = SceneRenderer(self.plan.layout, self.size, self.constants)
        except BaseException as exc:  # reported by start()
            self._error = exc
            self._ready.set()
            return
        try:
            while not self._stop.is_set():
                began = time.monotonic()
                with self._lock:
                    self._advance(began)
                    pose = self._pose
                self.frames.put(renderer.jpeg(*pose), captured_s=began)
                self._ready.set()
                rest = self._period_s - (time.monotonic() - began)
                if rest > 0 and self._stop.wait(rest):
                    break
        except BaseException as exc:
            self._error = exc
            self._ready.set()
        finally:
            renderer.close()

    def render_still(self, count: int) -> list[bytes]:
        """``count`` frames of the robot standing where it is (after the loop ended)."""
        if count <= 0:
            return []
        from agrivln.world import SceneRenderer

        with SceneRenderer(self.plan.layout, self.size, self.constants) as renderer:
            image = renderer.jpeg(*self.pose)
        return [image] * count

    def close(self) -> None:
        """Stop the camera thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def record(self) -> dict[str, Any]:
        """What to keep of the world: the source and the collisions."""
        return {"source": self.description, "collisions": self.collisions}
