"""A fast braille line plot for terminal widgets (numpy rasterisation, Rich segments).

Each terminal cell holds a 2 x 4 braille dot matrix, so a W x H cell plot has 2W x 4H dots;
with cells about twice as tall as wide the dots are close to square, which lets the N-E plane
be drawn to scale. Building a 70 x 20 cell plot of a few thousand points takes about a
millisecond, so plots can follow a streaming trial without stalling the event loop that also
streams the setpoints (a general-purpose plotting library takes tens of milliseconds here).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from rich.segment import Segment
from rich.style import Style
from textual.strip import Strip

__all__ = ["Series", "plot_strips"]

# dot (column, row) of the 2 x 4 braille matrix -> bit of U+2800 + bits
_BITS = np.array([[0x01, 0x02, 0x04, 0x40], [0x08, 0x10, 0x20, 0x80]], dtype=np.uint8)


@dataclass(frozen=True)
class Series:
    """One polyline: `x`, `y` (K,) data coordinates, drawn in Rich `color`; `points` also
    marks each vertex with a 2 x 2 dot block."""

    x: np.ndarray
    y: np.ndarray
    color: str
    points: bool = False


def _limits(series: Sequence[Series], pad: float = 0.05) -> tuple[float, float, float, float]:
    xs = [np.asarray(s.x, float) for s in series if len(s.x)]
    ys = [np.asarray(s.y, float) for s in series if len(s.y)]
    if not xs:
        return -1.0, 1.0, -1.0, 1.0
    x, y = np.concatenate(xs), np.concatenate(ys)
    x0, x1, y0, y1 = np.nanmin(x), np.nanmax(x), np.nanmin(y), np.nanmax(y)
    dx, dy = max(x1 - x0, 1e-6), max(y1 - y0, 1e-6)
    return x0 - pad * dx, x1 + pad * dx, y0 - pad * dy, y1 + pad * dy


def _equal_aspect(lim, w_dots: int, h_dots: int):
    """Widen one axis so one data unit spans as many dots across as up."""
    x0, x1, y0, y1 = lim
    sx, sy = (x1 - x0) / w_dots, (y1 - y0) / h_dots
    if sx > sy:
        c, half = (y0 + y1) / 2, sx * h_dots / 2
        return x0, x1, c - half, c + half
    c, half = (x0 + x1) / 2, sy * w_dots / 2
    return c - half, c + half, y0, y1


def _dots(s: Series, lim, w_dots: int, h_dots: int) -> tuple[np.ndarray, np.ndarray]:
    """Dot columns and rows (int arrays) covering the polyline of `s`."""
    x0, x1, y0, y1 = lim
    x = np.asarray(s.x, dtype=float)
    y = np.asarray(s.y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size == 0:
        return np.zeros(0, int), np.zeros(0, int)
    u = (x - x0) / (x1 - x0) * (w_dots - 1)
    v = (y1 - y) / (y1 - y0) * (h_dots - 1)  # row 0 at the top
    if x.size > 1:
        seg = np.hypot(np.diff(u), np.diff(v))
        s_cum = np.concatenate([[0.0], np.cumsum(seg)])
        n = max(2, int(s_cum[-1] * 2) + 1)  # half a dot apart along the line
        t = np.linspace(0.0, s_cum[-1], n)
        u, v = np.interp(t, s_cum, u), np.interp(t, s_cum, v)
    if s.points:
        pu = (x - x0) / (x1 - x0) * (w_dots - 1)
        pv = (y1 - y) / (y1 - y0) * (h_dots - 1)
        du, dv = np.meshgrid([-0.5, 0.5], [-0.5, 0.5])
        u = np.concatenate([u, (pu[:, None] + du.ravel()).ravel()])
        v = np.concatenate([v, (pv[:, None] + dv.ravel()).ravel()])
    c, r = np.rint(u).astype(int), np.rint(v).astype(int)
    keep = (c >= 0) & (c < w_dots) & (r >= 0) & (r < h_dots)
    return c[keep], r[keep]


def _tick(v: float) -> str:
    return f"{v:.2f}" if abs(v) < 100 else f"{v:.0f}"


def plot_strips(
    series: Sequence[Series],
    width: int,
    height: int,
    *,
    limits: tuple[float, float, float, float] | None = None,
    equal_aspect: bool = False,
    axis_style: str = "dim",
    x_ticks: Sequence[float] | None = None,
) -> list[Strip]:
    """`height` strips of `width` cells: a y-tick column, the plot, an x-tick row.

    `limits` = (x0, x1, y0, y1) in data units (default: the data's range plus 5 %);
    `equal_aspect` widens one range so both axes share a scale (dots are about square);
    `x_ticks` are the x values labelled below the plot (default: both ends and the middle).
    Series are drawn in order, a later one on top where they share a cell."""
    label_w = 6
    w, h = max(1, width - label_w - 1), max(1, height - 1)
    w_dots, h_dots = 2 * w, 4 * h
    lim = limits if limits is not None else _limits(series)
    if equal_aspect:
        lim = _equal_aspect(lim, w_dots, h_dots)
    bits = np.zeros((h, w), dtype=np.uint8)
    owner = np.full((h, w), -1, dtype=int)
    for i, s in enumerate(series):
        c, r = _dots(s, lim, w_dots, h_dots)
        if c.size == 0:
            continue
        cell_r, cell_c = r // 4, c // 2
        layer = np.zeros((h, w), dtype=np.uint8)
        np.bitwise_or.at(layer, (cell_r, cell_c), _BITS[c % 2, r % 4])
        drawn = layer > 0
        bits |= layer
        owner[drawn] = i
    styles = [Style.parse(s.color) for s in series]
    axis = Style.parse(axis_style)
    x0, x1, y0, y1 = lim
    y_labels = {0: _tick(y1), h - 1: _tick(y0)}
    if h >= 5:
        y_labels[(h - 1) // 2] = _tick((y0 + y1) / 2)
    strips = []
    for row in range(h):
        segs = [Segment(y_labels.get(row, "").rjust(label_w), axis), Segment("│", axis)]
        run_style, run = None, []
        for col in range(w):
            b = int(bits[row, col])
            style = styles[owner[row, col]] if b else None
            ch = chr(0x2800 + b) if b else " "
            if style is not run_style and run:
                segs.append(Segment("".join(run), run_style))
                run = []
            run_style = style
            run.append(ch)
        if run:
            segs.append(Segment("".join(run), run_style))
        strips.append(Strip(segs, width).crop_extend(0, width, None))
    ticks = list(x_ticks) if x_ticks is not None else [x0, (x0 + x1) / 2, x1]
    line = [" "] * (w + label_w + 1)
    for v in ticks:
        if not (x0 <= v <= x1):
            continue
        text = _tick(v) if x_ticks is None else f"{v:g}"
        pos = label_w + 1 + round((v - x0) / (x1 - x0) * (w - 1)) - len(text) // 2
        pos = min(max(pos, label_w + 1), len(line) - len(text))
        line[pos : pos + len(text)] = list(text)
    strips.append(Strip([Segment("".join(line)[:width], axis)], width).crop_extend(0, width, None))
    return strips
