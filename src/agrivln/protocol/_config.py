"""The constants of the A2A protocol and its named presets (spec sections 7 and 10)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

LoopRule = Literal["a2a", "a2a-tara"]


@dataclass(frozen=True)
class ProtocolConfig:
    """Every constant of the A2A protocol, with the defaults of ``specs/a2a-protocol.md`` §7."""

    name: str = "a2a"
    """The preset this configuration came from; every report names it."""
    step_ms: int = 200
    """Time between two decisions (0.2 s)."""
    first_scan_ms: int = 2000
    """First scan time of the outcome (§4): 2.0 s for ``a2a``, 4.0 s for ``a2a-tara``."""
    window_ms: int = 4000
    """Length of the window of answers judged at a scan time (§4)."""
    min_correct_fraction: float = 0.5
    """A window with fewer correct answers than this fraction is a deviation (§4)."""
    deviation_backoff_ms: int = 2000
    """A deviation found at scan time c is placed at c minus this (§4)."""
    extra_after_stop_ms: int = 400
    """The ``a2a`` loop goes on while floor(t) < T_stop + this (§2)."""
    stop_answers_to_end: int = 3
    """The loop ends right after this many ``[STOP]`` answers (§2)."""
    walking_speed_mps: float = 1.3
    """Metres per second of forward walking, for NE when ``length`` is not positive (§5)."""
    success_distance_m: float = 2.0
    """An episode succeeds when NE is below this (§5)."""
    loop_rule: LoopRule = "a2a"
    """How long the decision loop goes on (§10): ``a2a`` or ``a2a-tara``."""

    def __post_init__(self) -> None:
        for field_name in ("step_ms", "window_ms"):
            if getattr(self, field_name) <= 0:
                raise ValueError(f"ProtocolConfig.{field_name} must be positive")
        if self.loop_rule not in ("a2a", "a2a-tara"):
            raise ValueError(
                f"ProtocolConfig.loop_rule {self.loop_rule!r} is unknown (use 'a2a' or 'a2a-tara')"
            )

    @classmethod
    def preset(cls, name: str) -> ProtocolConfig:
        """The named preset of §10 (``a2a``, the default, or ``a2a-tara``).

        Raises:
            ValueError: for an unknown preset name.
        """
        try:
            return PRESETS[name]
        except KeyError:
            known = ", ".join(sorted(PRESETS))
            raise ValueError(f"unknown protocol preset {name!r} (known presets: {known})") from None

    def to_dict(self) -> dict[str, Any]:
        """Every field, for manifests and reports."""
        return asdict(self)

    def with_(self, **changes: Any) -> ProtocolConfig:
        """A copy with some fields changed."""
        return replace(self, **changes)


PRESETS: dict[str, ProtocolConfig] = {
    "a2a": ProtocolConfig(),
    "a2a-tara": ProtocolConfig(name="a2a-tara", first_scan_ms=4000, loop_rule="a2a-tara"),
}
"""The named presets of §10."""
