"""MDE's depth hint: the frame's depth shown to the decision VLM as a matrix, a map, or both.

A [`DepthHint`][] runs the estimator on the frame (cached per frame by perception) and
adds to the decision prompt one paragraph saying what the hint is, the matrix as a
``<depth_matrix>`` block (forms ``matrix`` and ``hybrid``) and the colour map as a second
image after the frame (forms ``map`` and ``hybrid``). Relative depth is never written as
metres: its matrix holds 0 (nearest in this frame) to 99 (farthest) and the paragraph says so.

Two styles (agent option ``depth_style``): ``authors``, as MDE-AgriVLN's code does it (each
cell is the depth at the cell's centre pixel, two decimals; the map is matplotlib's
``turbo_r`` over the 1st to 99th percentile), and ``agrivln`` (each cell is the median of its
pixels, one decimal; the map is OpenCV's JET from the nearest to the farthest pixel). Both
show depth along the camera's axis, as Depth Pro gives it and as the authors show it, and the
prompt calls it that.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agrivln.agents._prompts import SHIPPED_PROMPTS, PromptSet
from agrivln.models import Message
from agrivln.perception import DepthEstimator, DepthMap

DEPTH_FORMS = ("matrix", "map", "hybrid")
"""The forms of the hint (agent option ``depth``)."""
DEPTH_GRIDS = ("16x9", "32x18", "64x36")
"""The matrix sizes, columns x rows (agent option ``depth_grid``)."""
DEPTH_STYLES = ("authors", "agrivln")
"""How cells are read and the map is coloured (agent option ``depth_style``)."""
_DECIMALS = {"authors": 2, "agrivln": 1}
NO_DEPTH = "--"
"""A matrix cell with no depth (the sky)."""
_SCALES = {
    "metric": (
        "Each number is the depth in metres of what that cell shows: how far it lies in front "
        "of the camera, measured along the direction the camera faces (towards the sides of "
        "the wide view, the straight-line distance is larger than the depth)"
    ),
    "relative": (
        "The estimator gives only relative depth, so the numbers are NOT metres: each is a "
        "relative distance from 0 (the nearest thing in this image) to 99 (the farthest)"
    ),
}


def parse_grid(text: str) -> tuple[int, int]:
    """``"16x9"`` -> ``(16, 9)``.

    Raises:
        ValueError: for a size other than those of `DEPTH_GRIDS`.
    """
    if text not in DEPTH_GRIDS:
        raise ValueError(f"depth_grid {text!r}: choose one of {', '.join(DEPTH_GRIDS)}")
    cols, rows = text.split("x")
    return int(cols), int(rows)


def depth_cells(depth: DepthMap, cols: int, rows: int, style: str = "authors") -> np.ndarray:
    """The depth of each cell of a ``cols x rows`` grid (``rows x cols``; ``NaN`` where a
    cell has no depth).

    Cell ``(r, c)`` covers pixel rows ``floor(r*H/rows)`` up to ``floor((r+1)*H/rows)`` and
    likewise for columns. Style ``authors`` takes the pixel at the cell's centre (row
    ``floor((r+0.5)*H/rows)``, column likewise: at 640x360 and 16x9, pixels 20, 60, ... as
    MDE-AgriVLN's ``read_depth``); style ``agrivln`` the median of the cell's valid pixels.
    """
    values = depth.values
    height, width = values.shape
    if style == "authors":
        ys = [min(int((r + 0.5) * height / rows), height - 1) for r in range(rows)]
        xs = [min(int((c + 0.5) * width / cols), width - 1) for c in range(cols)]
        return values[np.ix_(ys, xs)].astype(np.float64)
    ys = [(r * height) // rows for r in range(rows + 1)]
    xs = [(c * width) // cols for c in range(cols + 1)]
    out = np.full((rows, cols), np.nan, np.float64)
    for r in range(rows):
        for c in range(cols):
            cell = values[ys[r] : max(ys[r + 1], ys[r] + 1), xs[c] : max(xs[c + 1], xs[c] + 1)]
            finite = cell[np.isfinite(cell)]
            if finite.size:
                out[r, c] = float(np.median(finite))
    return out


def depth_matrix_text(
    depth: DepthMap, cols: int = 16, rows: int = 9, style: str = "authors"
) -> str:
    """The matrix as text: one line per row, top first; metres to two decimals (style
    ``authors``) or one (``agrivln``) for metric depth, whole numbers 0..99 for relative depth,
    [`NO_DEPTH`][] for an empty cell."""
    cells = depth_cells(depth, cols, rows, style)
    cells[~np.isfinite(cells)] = np.nan
    if not depth.metric:
        cells = np.clip(np.rint(cells * 99.0), 0, 99)
    decimals = _DECIMALS[style]
    lines = []
    for row in cells:
        if depth.metric:
            lines.append(" ".join(NO_DEPTH if np.isnan(v) else f"{v:.{decimals}f}" for v in row))
        else:
            lines.append(" ".join(NO_DEPTH if np.isnan(v) else str(int(v)) for v in row))
    return "\n".join(lines)


def depth_colours(depth: DepthMap, style: str = "authors") -> np.ndarray:
    """The colour map (``height x width x 3`` RGB uint8), near red through yellow and green
    to far blue; black where there is no depth.

    Style ``authors`` (MDE-AgriVLN's ``render_depth_map``): the depth is clipped to its 1st and
    99th percentiles, scaled from 0 to 1 and coloured with matplotlib's ``turbo_r``. Style
    ``agrivln``: scaled from the nearest to the farthest pixel, coloured with OpenCV's JET.
    """
    import cv2

    values = depth.values.astype(np.float64)
    finite = np.isfinite(values)
    if not finite.any():
        return np.zeros((*values.shape, 3), np.uint8)
    if style == "authors":
        from matplotlib import colormaps

        lo, hi = np.percentile(values[finite], [1, 99])
        clipped = np.clip(values, lo, hi)
        t = np.where(finite, (clipped - lo) / (hi - lo if hi > lo else 1.0), 1.0)
        rgb = np.ascontiguousarray(colormaps["turbo_r"](t, bytes=True)[..., :3])
        rgb[~finite] = 0
        return rgb
    lo, hi = float(values[finite].min()), float(values[finite].max())
    t = np.where(finite, (values - lo) / (hi - lo if hi > lo else 1.0), 1.0)
    # JET runs blue (0) to red (255): near (t = 0) becomes 255, red.
    grey = np.rint((1.0 - t) * 255).astype(np.uint8)
    bgr = cv2.applyColorMap(grey, cv2.COLORMAP_JET)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    rgb[~finite] = 0
    return rgb


def encode_png(rgb: np.ndarray) -> bytes:
    """PNG bytes of an RGB array."""
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("OpenCV could not encode a PNG")
    return buf.tobytes()


@dataclass(frozen=True)
class PromptAddition:
    """What a module adds to one decision prompt."""

    system_text: str = ""
    """A paragraph for the end of the system message."""
    user_text: str = ""
    """A block for the end of the last user message."""
    images: tuple[bytes, ...] = ()
    """Images sent after the frame."""
    record: dict[str, Any] = field(default_factory=dict)
    """What the step record keeps of it."""


def with_addition(messages: list[Message], addition: PromptAddition) -> list[Message]:
    """``messages`` with the paragraph, the block and the images of ``addition`` added."""
    out = list(messages)
    if addition.system_text:
        first = next((i for i, m in enumerate(out) if m.role == "system"), None)
        if first is None:
            out.insert(0, Message("system", addition.system_text))
        else:
            m = out[first]
            out[first] = Message("system", f"{m.text}\n\n{addition.system_text}", m.images)
    last = max(i for i, m in enumerate(out) if m.role == "user")
    m = out[last]
    text = f"{m.text}\n\n{addition.user_text}" if addition.user_text else m.text
    out[last] = Message("user", text, m.images + addition.images)
    return out


class DepthHint:
    """The MDE module: depth of each frame, as a hint in the decision prompt.

    Args:
        estimator: where depth comes from (``load_depth_estimator(spec)``).
        form: ``matrix``, ``map`` or ``hybrid``.
        grid: the matrix size, one of `DEPTH_GRIDS`.
        prompts: where the hint's templates come from (default: the shipped ones).
        style: ``authors`` or ``agrivln`` (`DEPTH_STYLES`; see the module docstring).
    """

    def __init__(
        self,
        estimator: DepthEstimator,
        form: str = "matrix",
        grid: str = "16x9",
        prompts: PromptSet | None = None,
        style: str = "authors",
    ):
        if form not in DEPTH_FORMS:
            raise ValueError(f"depth={form!r}: choose one of {', '.join(DEPTH_FORMS)}")
        if style not in DEPTH_STYLES:
            raise ValueError(f"depth_style={style!r}: choose one of {', '.join(DEPTH_STYLES)}")
        self.style = style
        self.estimator = estimator
        self.form = form
        self.grid = parse_grid(grid)
        self.template = (prompts or SHIPPED_PROMPTS).get(f"depth_{form}")

    async def addition(self, image_jpeg: bytes) -> PromptAddition:
        """The hint for one frame (the estimator runs in a worker thread)."""
        depth = await asyncio.to_thread(self.estimator.estimate, image_jpeg)
        return self.for_depth(depth)

    def for_depth(self, depth: DepthMap) -> PromptAddition:
        """The hint for a depth map already at hand."""
        cols, rows = self.grid
        values: dict[str, str] = {"scale": _SCALES[depth.kind], "grid": f"{cols}x{rows}"}
        record: dict[str, Any] = {
            "form": self.form,
            "style": self.style,
            "estimator": self.estimator.name,
            "kind": depth.kind,
            "prompt_hash": self.template.sha256,
        }
        if self.form in ("matrix", "hybrid"):
            values["matrix"] = depth_matrix_text(depth, cols, rows, self.style)
            record["grid"] = f"{cols}x{rows}"
            record["matrix"] = values["matrix"]
        images: tuple[bytes, ...] = ()
        if self.form in ("map", "hybrid"):
            images = (encode_png(depth_colours(depth, self.style)),)
        rendered = self.template.render((), **values)
        system = "\n\n".join(m.text for m in rendered if m.role == "system")
        user = "\n\n".join(m.text for m in rendered if m.role == "user")
        return PromptAddition(system, user, images, record)
