"""The console's widgets. Each renders a `ConsoleView` (the engine's state at one instant);
none of them decides anything or talks to the engine.

The plots are drawn with `gcs.tui.canvas` (braille dots, about a millisecond per redraw);
tables and logs are Textual's own widgets.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from rich.text import Text
from textual.reactive import reactive
from textual.strip import Strip
from textual.widget import Widget
from textual.widgets import DataTable, RichLog, Static

from gcs.engine.events import Event
from gcs.engine.state import CampaignState, TrialResult
from gcs.tui.canvas import Series, plot_strips

__all__ = [
    "COMMANDS",
    "CommandStatus",
    "ConsoleView",
    "EventLog",
    "GatePanel",
    "LearningCurve",
    "LinkPanel",
    "MissionPanel",
    "MocapPanel",
    "PathPlot",
    "TrialTable",
    "format_event",
]

COMMANDS: dict[str, tuple[str, str]] = {
    # action / engine command name -> (key, label)
    "takeoff": ("t", "take off"),
    "trial": ("n", "next trial"),
    "auto": ("a", "auto-run"),
    "pause": ("p", "pause"),
    "hold": ("h", "hold"),
    "land": ("l", "land"),
    "kill": ("k", "kill"),
    "edit": ("e", "edit learner"),
}
"""The engine commands the console offers, in footer order (the keys are fixed)."""


@dataclass(frozen=True, eq=False)
class ConsoleView:
    """What every panel renders: the engine's `state`, the N-E plot arrays of
    `Campaign.plot_data()` (`desired`, `input`, `actual`, `previous`; (K, 3) NED m) and `now`,
    the monotonic time [s] of the snapshot (for "time in phase"). Compared by identity: each
    snapshot is new."""

    state: CampaignState
    plot: dict[str, np.ndarray] = field(default_factory=dict)
    now: float = 0.0


# ------------------------------------------------------------------------------ formatting


def _num(x: float | None, spec: str, scale: float = 1.0, none: str = "-") -> str:
    if x is None or not math.isfinite(x):
        return none
    return format(x * scale, spec)


def _flag(ok: bool, yes: str, no: str, bad_style: str = "bold red") -> Text:
    return Text(yes, style="bold green") if ok else Text(no, style=bad_style)


def _rows(rows: Sequence[tuple[str, Text | str]]) -> Text:
    out = Text()
    for i, (label, value) in enumerate(rows):
        if i:
            out.append("\n")
        out.append(f"{label:<9}", style="dim")
        out.append(value if isinstance(value, Text) else Text(value))
    return out


_HEALTH_NAMES = {
    "is_gyrometer_calibration_ok": "gyro",
    "is_accelerometer_calibration_ok": "accel",
    "is_magnetometer_calibration_ok": "mag",
    "is_local_position_ok": "local pos",
    "is_global_position_ok": "global pos",
    "is_home_position_ok": "home",
    "is_armable": "armable",
}
_INDOOR_OPTIONAL = {  # not needed to fly indoors on mocap: not shown as a problem
    "is_global_position_ok",
    "is_home_position_ok",
    "is_magnetometer_calibration_ok",
}


def format_event(event: Event, t_ref: float) -> Text:
    """One log line: time since `t_ref` [s], kind and message; warnings yellow, errors and
    failsafes red."""
    dt = max(0.0, event.t - t_ref)
    minutes, seconds = divmod(dt, 60.0)
    line = Text(f"{int(minutes):02d}:{seconds:04.1f} ", style="dim")
    style = ""
    if event.level == "error" or event.kind in ("failsafe", "abort"):
        style = "bold red"
    elif event.level == "warning":
        style = "yellow"
    elif event.kind == "trial_result":
        style = "bold"
    line.append(f"{event.kind:<12.12}", style=style or "cyan")
    line.append(" ")
    line.append(event.message, style=style)
    return line


# ------------------------------------------------------------------------------ panels


class _Panel(Static):
    """A bordered text panel rendering `view` (a ConsoleView) through `describe(view)`."""

    view: reactive[ConsoleView | None] = reactive(None, layout=False)
    TITLE = ""

    def on_mount(self) -> None:
        self.border_title = self.TITLE

    def watch_view(self, view: ConsoleView | None) -> None:
        text = Text("-", style="dim") if view is None else self.describe(view)
        if text != getattr(self, "_shown_text", None):  # repaint only what changed
            self._shown_text = text
            self.update(text, layout=False)

    def describe(self, view: ConsoleView) -> Text:  # pragma: no cover - abstract
        raise NotImplementedError


class LinkPanel(_Panel):
    """Link and vehicle: connected, armed, flight mode, landed state, battery, health."""

    TITLE = "Link & vehicle"

    def describe(self, view: ConsoleView) -> Text:
        v = view.state.vehicle
        battery = (
            "-"
            if not math.isfinite(v.battery_percent)
            else f"{v.battery_percent:.0f} %  {_num(v.battery_voltage, '.1f')} V"
        )
        failing = [
            _HEALTH_NAMES.get(k, k)
            for k, ok in v.health.items()
            if not ok and k not in _INDOOR_OPTIONAL
        ]
        if not v.health:
            health = Text("-", style="dim")
        elif failing:
            health = Text("no " + ", ".join(failing), style="bold red")
        else:
            health = Text("OK", style="bold green")
        mode_style = "bold green" if v.flight_mode == "OFFBOARD" else "bold"
        return _rows(
            [
                ("link", _flag(v.connected, "CONNECTED", "NO LINK")),
                ("armed", _flag(not v.armed, "disarmed", "ARMED", "bold yellow")),
                ("mode", Text(v.flight_mode, style=mode_style)),
                ("landed", v.landed_state),
                ("battery", battery),
                ("health", health),
            ]
        )


class MocapPanel(_Panel):
    """Mocap: receiving, rate [Hz], age [ms], last pose (NED m)."""

    TITLE = "Mocap"

    def describe(self, view: ConsoleView) -> Text:
        m = view.state.mocap
        age = "-" if not math.isfinite(m.age_s) else f"{m.age_s * 1e3:.0f} ms"
        pos = m.pos
        rows = [
            ("status", _flag(m.receiving, "RECEIVING", "STALE" if pos is not None else "NONE")),
            ("rate", f"{m.rate_hz:.0f} Hz"),
            ("age", age),
        ]
        for name, i in (("N", 0), ("E", 1), ("D", 2)):
            rows.append((name, "-" if pos is None else f"{pos[i]:+.3f} m"))
        if any(m.refused.values()) or m.alarm:  # refused samples (gcs.mocap.checks)
            rows.append(("refused", " ".join(f"{k} {v}" for k, v in m.refused.items() if v)))
        if m.alarm:
            rows.append(("alarm", _flag(False, "", "NOT TRUSTED")))
        return _rows(rows)


_PHASE_STYLE = {
    "trial": "bold black on green",
    "gate": "bold black on yellow",
    "hover": "bold green",
    "takeoff": "bold cyan",
    "return": "bold cyan",
    "learn": "bold magenta",
    "land": "bold cyan",
    "hold": "bold yellow",
    "pilot": "bold white on red",
    "link-lost": "bold white on red",
    "killed": "bold white on red",
    "error": "bold white on red",
    "done": "bold green",
}


class MissionPanel(_Panel):
    """Mission: phase, trial j of N, time in phase, what is running, pause."""

    TITLE = "Mission"

    def describe(self, view: ConsoleView) -> Text:
        s = view.state
        phase = Text(f" {s.phase.upper()} ", style=_PHASE_STYLE.get(s.phase, "bold"))
        trial = (
            f"{s.j + 1} of {s.n_trials} (j={s.j})"
            if s.j < s.n_trials
            else f"all {s.n_trials} flown"
        )
        since = max(0.0, view.now - s.phase_since) if view.now else 0.0
        rows = [
            ("phase", phase),
            ("trial", trial),
            ("done", f"{s.completed} of {s.n_trials}"),
            ("in phase", f"{since:.1f} s"),
            ("running", s.busy or "-"),
        ]
        flags = []
        if s.paused:
            flags.append(Text("PAUSE after trial", style="bold yellow"))
        if s.pilot_control:
            flags.append(Text("PILOT HAS CONTROL", style="bold red"))
        rows.append(("", Text("  ").join(flags) if flags else Text("")))
        return _rows(rows)


class GatePanel(_Panel):
    """Initial-state gate: distance and speed against their thresholds, dwell, PASS / WAIT."""

    TITLE = "Initial-state gate"

    def describe(self, view: ConsoleView) -> Text:
        g = view.state.gate
        if g is None:
            return _rows([("state", Text("not yet", style="dim"))])
        style = {"PASS": "bold black on green", "WAIT": "bold black on yellow"}.get(
            g.state, "bold white on red"
        )
        d_ok, v_ok = g.distance <= g.radius, g.speed <= g.speed_limit
        return _rows(
            [
                ("state", Text(f" {g.state} ", style=style)),
                (
                    "dist",
                    Text(
                        f"{g.distance * 100:.1f}/{g.radius * 100:.1f} cm",
                        style="green" if d_ok else "yellow",
                    ),
                ),
                (
                    "speed",
                    Text(
                        f"{g.speed * 100:.1f}/{g.speed_limit * 100:.1f} cm/s",
                        style="green" if v_ok else "yellow",
                    ),
                ),
                ("dwell", f"{g.dwell_left:.1f} s left"),
                ("waited", f"{g.elapsed:.1f} s"),
            ]
        )


# ------------------------------------------------------------------------------ plots


def _thin(a: np.ndarray, n_max: int = 1500) -> np.ndarray:
    a = np.asarray(a, dtype=float).reshape(-1, 3)
    if len(a) > n_max:
        a = a[np.linspace(0, len(a) - 1, n_max).astype(int)]
    return a[np.all(np.isfinite(a), axis=1)]


class _Plot(Widget):
    """A braille plot (gcs.tui.canvas) redrawn only when its data or its size change."""

    DEFAULT_CSS = "_Plot { width: 1fr; height: 1fr; }"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._series: list[Series] = []
        self._options: dict = {}
        self._key: tuple | None = None
        self._strips: list[Strip] = []
        self._strips_for: tuple | None = None

    def set_series(self, key: tuple, series: list[Series], **options) -> None:
        if key == self._key:
            return
        self._key, self._series, self._options = key, series, options
        self._strips_for = None
        self.refresh()

    def render_line(self, y: int) -> Strip:
        size = (self.size.width, self.size.height)
        if self._strips_for != size:
            self._strips = plot_strips(self._series, *size, **self._options)
            self._strips_for = size
        return self._strips[y] if y < len(self._strips) else Strip.blank(size[0])


class PathPlot(_Plot):
    """The N-E plane to scale (east right, north up): desired path, current input U_j, this
    trial's and the previous trial's measured path."""

    SERIES = (
        ("desired", "desired", "#8a8a8a"),
        ("input", "input U_j", "#3a96dd"),
        ("previous", "previous", "#c239b3"),
        ("actual", "this trial", "#3fd13f"),
    )

    def on_mount(self) -> None:
        self.border_title = "N-E plane (m), north up"
        self.border_subtitle = "  ".join(
            f"[{color}]━━[/] {label}" for _, label, color in self.SERIES
        )

    def show(self, plot: dict[str, np.ndarray]) -> None:
        key = tuple(
            (name, len(plot.get(name, ())), id(plot.get(name))) for name, _, _ in self.SERIES
        )
        series = []
        for name, _, color in self.SERIES:
            a = _thin(plot.get(name, np.zeros((0, 3))))
            series.append(Series(a[:, 1], a[:, 0], color))
        desired = _thin(plot.get("desired", np.zeros((0, 3))))
        limits = None
        if len(desired) >= 2:  # frame the desired path, not a stray sample
            e0, e1 = desired[:, 1].min(), desired[:, 1].max()
            n0, n1 = desired[:, 0].min(), desired[:, 0].max()
            pe, pn = 0.15 * max(e1 - e0, 0.2), 0.15 * max(n1 - n0, 0.2)
            limits = (e0 - pe, e1 + pe, n0 - pn, n1 + pn)
        self.set_series(key, series, limits=limits, equal_aspect=True)


class LearningCurve(_Plot):
    """e_pos_j / e_pos_0 over the trials that flew."""

    def on_mount(self) -> None:
        self.border_title = "Learning curve e_pos_j / e_pos_0"

    def show(self, results: Sequence[TrialResult]) -> None:
        pts = [(r.j, r.ratio) for r in results if r.ok and r.ratio is not None]
        key = tuple(pts)
        if key == self._key:
            return
        if pts:
            js = np.array([p[0] for p in pts], float)
            ratios = np.array([p[1] for p in pts], float)
            self.border_subtitle = f"j={pts[-1][0]}: {pts[-1][1] * 100:.1f} %"
        else:
            js = ratios = np.zeros(0)
            self.border_subtitle = ""
        top = max(1.05, float(ratios.max()) * 1.05) if len(ratios) else 1.05
        last = max(int(js.max()) if len(js) else 0, 1)
        self.set_series(
            key,
            [Series(js, ratios, "#3fd13f", points=True)],
            limits=(-0.3, last + 0.3, 0.0, top),
            x_ticks=list(range(0, last + 1, max(1, (last + 1) // 8))),
        )


# ------------------------------------------------------------------------------ table / log


class TrialTable(DataTable):
    """One row per trial: j, e_pos, ratio, change, update time, status."""

    COLUMNS = ("j", "e_pos m", "ratio %", "change %", "upd ms", "status")

    def on_mount(self) -> None:
        self.border_title = "Trials"
        self.cursor_type = "none"
        self.zebra_stripes = True
        for c in self.COLUMNS:
            self.add_column(c, key=c)
        self._shown: tuple[TrialResult, ...] = ()

    def show(self, results: Sequence[TrialResult]) -> None:
        results = tuple(results)
        if tuple(map(repr, results)) == tuple(map(repr, self._shown)):  # NaN-safe, by value
            return
        self.clear()
        for r in results:
            status = Text(r.status, style="green" if r.ok else "bold red")
            self.add_row(
                str(r.j),
                _num(r.e_pos, ".4f"),
                _num(r.ratio, ".1f", 100),
                _num(r.change, "+.1f", 100),
                _num(r.update_ms, ".0f"),
                status,
                key=str(r.j),
            )
        self._shown = results
        if results:
            self.move_cursor(row=len(results) - 1)


class EventLog(RichLog):
    """The campaign's events, newest last; warnings and failsafes highlighted."""

    def on_mount(self) -> None:
        self.border_title = "Events"
        self.t_ref: float | None = None

    def add(self, event: Event) -> None:
        if self.t_ref is None:
            self.t_ref = event.t
        self.write(format_event(event, self.t_ref))


class CommandStatus(Static):
    """Why commands are disabled now, and the operator's last message (a reply to a key)."""

    view: reactive[ConsoleView | None] = reactive(None, layout=False)
    message: reactive[Text | str] = reactive("", layout=False)

    def _redraw(self) -> None:
        msg = self.message
        line = msg.copy() if isinstance(msg, Text) else Text(msg)
        line.append("\n")
        view = self.view
        if view is not None:
            off = [
                (COMMANDS[name], why)
                for name, why in view.state.commands.items()
                if why is not None and name in COMMANDS
            ]
            if off:
                line.append("disabled ", style="dim")
                for i, ((key, _), why) in enumerate(off):
                    if i:
                        line.append(" · ", style="dim")
                    line.append(key, style="bold")
                    line.append(f" {why}", style="dim")
        line.no_wrap = True
        line.overflow = "ellipsis"
        if line != getattr(self, "_shown_text", None):
            self._shown_text = line
            self.update(line, layout=False)

    def watch_view(self, view: ConsoleView | None) -> None:
        self._redraw()

    def watch_message(self, message) -> None:
        self._redraw()
