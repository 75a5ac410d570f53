"""Inline SVG for the HTML viewer: bar charts, the episode timeline, the top-down trajectory.

Every string that comes from a record goes through [`html.escape`][]; the SVG is pasted
into the page as markup, so nothing here may emit unescaped text.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from html import escape

from agrivln._time import STEP_MS
from agrivln.actions import Action
from agrivln.evaluation import ClosedLoopRecord, EpisodeRecord, LabelSpan
from agrivln.protocol import SubtaskState

ACTION_COLOURS: dict[Action, str] = {
    Action.FORWARD: "#9ccc65",
    Action.LEFT_ROTATE: "#4fc3f7",
    Action.RIGHT_ROTATE: "#ffb74d",
    Action.STOP: "#e57373",
    Action.WAIT: "#cfcfcf",
}
"""Fill of each action in the timeline rows (the legend on the page uses the same)."""

ACTION_ABBREVIATIONS: dict[Action, str] = {
    Action.FORWARD: "FWD",
    Action.LEFT_ROTATE: "LEFT",
    Action.RIGHT_ROTATE: "RIGHT",
    Action.STOP: "STOP",
    Action.WAIT: "WAIT",
}
"""Short action names for step labels in the viewer and the figures."""

STATE_COLOURS: dict[SubtaskState, str] = {
    "pending": "#b5b5b5",
    "doing": "#1e6fd9",
    "done": "#2e9e4f",
}
"""The paper's subtask-state colours: grey pending, blue doing, green done."""

SERIES_COLOURS = ("#1e6fd9", "#e0793a", "#2e9e4f", "#8e44ad", "#c0392b", "#7f8c8d")
RIGHT, WRONG = "#2e9e4f", "#d32f2f"


def _num(value: float) -> str:
    return f"{value:.1f}".rstrip("0").rstrip(".")


def bar_chart(
    title: str,
    categories: Sequence[str],
    series: Sequence[tuple[str, Sequence[float | None]]],
    *,
    max_value: float | None = None,
    value_format: str = "{:.2f}",
    notes: Sequence[str] | None = None,
) -> str:
    """A grouped vertical bar chart.

    Args:
        title: shown above the chart.
        categories: one group of bars per category (x axis).
        series: ``(name, values)`` pairs, one bar per category each; ``None`` draws no bar.
        max_value: top of the y axis (the largest value when not given).
        value_format: how values are written above the bars.
        notes: a small line under each category (``n=12``).
    """
    n_series = max(1, len(series))
    bar_w, gap = 20, 18
    longest = max([len(c) for c in categories] + [1])
    group_w = max(n_series * bar_w + gap, 6.5 * longest + 8)
    left, top, plot_h = 38, 26, 120
    width = round(left + max(1, len(categories)) * group_w + 10)
    height = top + plot_h + 40 + (14 if n_series > 1 else 0)
    values = [v for _, vals in series for v in vals if v is not None]
    top_value = max_value if max_value is not None else max([*values, 0.0]) or 1.0
    out = [
        f'<svg class="chart" xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'role="img" aria-label="{escape(title)}">',
        f'<text x="4" y="14" font-weight="600">{escape(title)}</text>',
    ]
    for k in range(5):
        v = top_value * k / 4
        y = top + plot_h - plot_h * k / 4
        out.append(
            f'<line x1="{left}" x2="{width - 6}" y1="{y:.1f}" y2="{y:.1f}" stroke="#e3e6e9"/>'
        )
        out.append(
            f'<text x="{left - 4}" y="{y + 3:.1f}" text-anchor="end">{_num(v) if top_value >= 2 else f"{v:.2f}"}</text>'
        )
    for c, category in enumerate(categories):
        gx = left + c * group_w + (group_w - n_series * bar_w) / 2
        for s, (name, vals) in enumerate(series):
            value = vals[c] if c < len(vals) else None
            if value is None:
                continue
            h = 0 if top_value == 0 else plot_h * min(value, top_value) / top_value
            x = gx + s * bar_w
            colour = SERIES_COLOURS[s % len(SERIES_COLOURS)]
            out.append(
                f'<rect x="{x:.1f}" y="{top + plot_h - h:.1f}" width="{bar_w - 3}" height="{h:.1f}" '
                f'fill="{colour}"><title>{escape(name)} · {escape(category)}: '
                f"{escape(value_format.format(value))}</title></rect>"
            )
            out.append(
                f'<text x="{x + (bar_w - 3) / 2:.1f}" y="{top + plot_h - h - 3:.1f}" '
                f'text-anchor="middle" font-size="9">{escape(value_format.format(value))}</text>'
            )
        cx = gx + n_series * bar_w / 2
        out.append(
            f'<text x="{cx:.1f}" y="{top + plot_h + 14}" text-anchor="middle">{escape(category)}</text>'
        )
        if notes and c < len(notes):
            out.append(
                f'<text x="{cx:.1f}" y="{top + plot_h + 27}" text-anchor="middle" fill="#66707a" '
                f'font-size="9">{escape(notes[c])}</text>'
            )
    if n_series > 1:
        x = left
        for s, (name, _) in enumerate(series):
            colour = SERIES_COLOURS[s % len(SERIES_COLOURS)]
            out.append(f'<rect x="{x}" y="{height - 12}" width="9" height="9" fill="{colour}"/>')
            out.append(f'<text x="{x + 12}" y="{height - 4}">{escape(name[:40])}</text>')
            x += 20 + 6 * min(len(name), 40)
    out.append("</svg>")
    return "".join(out)


def expert_action_at(labels: Sequence[LabelSpan], time_ms: int) -> Action | None:
    """The label action covering ``time_ms`` (``start <= t < end``), from a record's labels."""
    for label in labels:
        if round(label.start_s * 1000) <= time_ms < round(label.end_s * 1000):
            return label.action
    return None


def timeline_svg(record: EpisodeRecord, axis_steps: int, *, x0: int, cw: float) -> str:
    """The episode at a glance: expert actions, answers, judgements, subtask states, markers.

    One column per 0.2 s step; the markers are the agent's stop or deviation point and the
    expert's STOP (the start of the first ``[STOP]`` label).
    """
    steps = record.steps
    subtasks = [s.subtask for s in record.subtask_list]
    n_states = max([len(s.subtask_states or []) for s in steps] + [len(subtasks)])
    row_h = 15
    y_expert, y_agent, y_judge, y_states = 18, 18 + row_h, 18 + 2 * row_h, 18 + 3 * row_h + 4
    height = y_states + n_states * row_h + 36
    width = x0 + axis_steps * cw + 110
    r = max(2.0, min(cw / 2 - 1, 5.0))
    out = [
        f'<svg class="timeline" xmlns="http://www.w3.org/2000/svg" width="{width:.0f}" '
        f'height="{height}" role="img" aria-label="episode timeline">',
        f'<rect class="cursor" x="{x0}" y="14" width="{cw:.2f}" height="{height - 46}"/>',
    ]
    names = ["expert", "agent", "right?"] + [
        f"{k + 1}. {subtasks[k][:11] + '…' if k < len(subtasks) and len(subtasks[k]) > 12 else (subtasks[k] if k < len(subtasks) else '')}"
        for k in range(n_states)
    ]
    for k, name in enumerate(names):
        y = [y_expert, y_agent, y_judge][k] if k < 3 else y_states + (k - 3) * row_h
        full = subtasks[k - 3] if 3 <= k < 3 + len(subtasks) else name
        out.append(f'<text x="2" y="{y + 10}"><title>{escape(full)}</title>{escape(name)}</text>')
    labels = record.labels
    for i in range(axis_steps):
        x = x0 + i * cw
        if i % 5 == 0:
            out.append(f'<text x="{x:.1f}" y="10">{i * STEP_MS // 1000}s</text>')
            out.append(
                f'<line x1="{x:.1f}" x2="{x:.1f}" y1="12" y2="{height - 32}" stroke="#eef0f2"/>'
            )
        expert = expert_action_at(labels, i * STEP_MS)
        if expert:
            out.append(
                f'<rect x="{x:.1f}" y="{y_expert}" width="{cw:.2f}" height="{row_h - 3}" '
                f'fill="{ACTION_COLOURS.get(expert, "#eee")}"/>'
            )
    for i, step in enumerate(steps):
        x = x0 + i * cw
        action = step.action
        fill = ACTION_COLOURS[action] if action is not None else "#ffffff"
        out.append(
            f'<rect x="{x + 0.5:.1f}" y="{y_agent}" width="{max(cw - 1, 1):.2f}" height="{row_h - 3}" '
            f'fill="{fill}" stroke="{"#999" if not action else fill}"/>'
        )
        cx = x + cw / 2
        colour = RIGHT if step.correct else WRONG
        out.append(f'<circle cx="{cx:.1f}" cy="{y_judge + 6}" r="{r:.1f}" fill="{colour}"/>')
        for k, state in enumerate(step.subtask_states or []):
            fill = STATE_COLOURS[state]
            out.append(
                f'<circle cx="{cx:.1f}" cy="{y_states + k * row_h + 6}" r="{r:.1f}" fill="{fill}"/>'
            )
    bottom = height - 32
    for time_s, text, colour in markers(record):
        i = round(time_s * 1000 / STEP_MS)
        x = x0 + i * cw + cw / 2
        out.append(
            f'<line x1="{x:.1f}" x2="{x:.1f}" y1="14" y2="{bottom}" stroke="{colour}" '
            f'stroke-width="2" stroke-dasharray="4 2"/>'
        )
        by_expert = text.startswith("expert")
        anchor, dx, dy = ("end", -3, 24) if by_expert else ("start", 3, 12)
        out.append(
            f'<text x="{x + dx:.1f}" y="{bottom + dy}" text-anchor="{anchor}" fill="{colour}" '
            f'font-weight="600">{escape(text)}</text>'
        )
    for i in range(axis_steps):
        out.append(
            f'<rect class="col" data-step="{i}" x="{x0 + i * cw:.1f}" y="0" width="{cw:.2f}" '
            f'height="{height}" fill="transparent"><title>{_num(i * STEP_MS / 1000)} s</title></rect>'
        )
    out.append("</svg>")
    return "".join(out)


def markers(record: EpisodeRecord) -> list[tuple[float, str, str]]:
    """``(time_s, text, colour)`` of the agent's stop or deviation point and the expert's STOP."""
    found: list[tuple[float, str, str]] = []
    score = record.score
    if score is not None and score.outcome == "stop":
        stop_s = score.stop_time_s
        found.append((stop_s, f"agent STOP {stop_s:.1f} s", RIGHT if score.sr else "#c25d00"))
    elif score is not None and score.outcome == "deviation":
        found.append((score.stop_time_s, f"deviation at {score.stop_time_s:.1f} s", WRONG))
    t_stop = record.t_stop_s
    if t_stop is not None:
        found.append((t_stop, f"expert STOP {t_stop:.1f} s", "#222222"))
    return found


def trajectory_svg(
    closed_loop: ClosedLoopRecord, size_px: int = 320
) -> tuple[str, list[list[float]]]:
    """Top-down view of the agent's trajectory against the expert path.

    Returns:
        The SVG markup and one ``[x_px, y_px, rotation_deg]`` pose per trajectory point, for
        the cursor marker the page moves.
    """
    traj = [p for p in closed_loop.trajectory if len(p) >= 2]
    expert = [p for p in closed_loop.expert_path if len(p) >= 2]
    goal = closed_loop.goal
    points = [*traj, *expert, *([goal] if goal is not None and len(goal) >= 2 else [])]
    if not points:
        return '<p class="muted">No trajectory recorded.</p>', []
    xs = [float(p[0]) for p in points]
    ys = [float(p[1]) for p in points]
    span = max(max(xs) - min(xs), max(ys) - min(ys), 1.0)
    pad = 16
    scale = (size_px - 2 * pad) / span
    cx, cy = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2

    def px(p: Sequence[float]) -> tuple[float, float]:
        return (size_px / 2 + (float(p[0]) - cx) * scale, size_px / 2 - (float(p[1]) - cy) * scale)

    def line(pts: Sequence[Sequence[float]]) -> str:
        return " ".join(f"{x:.1f},{y:.1f}" for x, y in map(px, pts))

    out = [
        f'<svg class="trajectory" xmlns="http://www.w3.org/2000/svg" width="{size_px}" height="{size_px}" '
        'role="img" aria-label="trajectory against the expert path">'
    ]
    grid = 10 ** math.floor(math.log10(span)) if span > 0 else 1.0
    if span / grid < 3:
        grid /= 2
    gx0 = math.floor((cx - size_px / 2 / scale) / grid) * grid
    gy0 = math.floor((cy - size_px / 2 / scale) / grid) * grid
    for k in range(int(size_px / scale / grid) + 2):
        x, _ = px((gx0 + k * grid, cy))
        _, y = px((cx, gy0 + k * grid))
        out.append(f'<line x1="{x:.1f}" x2="{x:.1f}" y1="0" y2="{size_px}" stroke="#e2e8dc"/>')
        out.append(f'<line x1="0" x2="{size_px}" y1="{y:.1f}" y2="{y:.1f}" stroke="#e2e8dc"/>')
    out.append(
        f'<text x="4" y="{size_px - 4}" font-size="10" fill="#66707a">grid {grid:g} m</text>'
    )
    if expert:
        out.append(
            f'<polyline points="{line(expert)}" fill="none" stroke="#555" stroke-width="2" stroke-dasharray="6 3"/>'
        )
    if traj:
        out.append(
            f'<polyline points="{line(traj)}" fill="none" stroke="#1e6fd9" stroke-width="2.5"/>'
        )
        sx, sy = px(traj[0])
        out.append(f'<circle cx="{sx:.1f}" cy="{sy:.1f}" r="4" fill="#222"/>')
    if goal is not None and len(goal) >= 2:
        gx, gy = px(goal)
        out.append(
            f'<circle cx="{gx:.1f}" cy="{gy:.1f}" r="6" fill="none" stroke="#d32f2f" stroke-width="2"/>'
        )
    poses = []
    for p in traj:
        x, y = px(p)
        yaw = float(p[2]) if len(p) > 2 else 0.0
        poses.append([round(x, 1), round(y, 1), round(-math.degrees(yaw), 1)])
    if poses:
        x, y, deg = poses[0]
        out.append(
            f'<g class="pose" transform="translate({x},{y}) rotate({deg})">'
            '<polygon points="9,0 -6,-6 -6,6" fill="#e0793a" stroke="#fff"/></g>'
        )
    out.append("</svg>")
    return "".join(out), poses
