"""Self-contained HTML report with inline SVG plots (no plotting dependency).

Per person: vertical GRF per foot over time with the stance phases shaded, joint torques of
hips / knees / ankles (flexion hinges), the contact timeline of the four contact points, and
the CoM against the base of support (x and y extent of the support polygon) over time. A
summary table (processing counts, what was skipped, accuracy if known) goes on top.
"""
from __future__ import annotations

import html
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Optional, Sequence

import numpy as np

from ..core.errors import InputShapeError

CONTACT_NAMES = ("l_heel", "l_forefoot", "r_heel", "r_forefoot")
#: hinge base names plotted in the torque panel
TORQUE_JOINTS = ("l_hip_flexion", "r_hip_flexion", "l_knee_flexion", "r_knee_flexion",
                 "l_ankle_flexion", "r_ankle_flexion")


def torque_columns(joint_names: list, person_id: str) -> tuple[list, list]:
    """Indices into ``joint_names`` (the model's ``<joint>_<id>`` names) of the plotted
    :data:`TORQUE_JOINTS` present, and their names without the id suffix."""
    short = [n[:-(len(person_id) + 1)] if n.endswith("_" + person_id) else n for n in joint_names]
    idx = [short.index(j) for j in TORQUE_JOINTS if j in short]
    return idx, [short[i] for i in idx]
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b")


@dataclass
class ReportSeries:
    """Time series of one person for the report (T frames; NaN = unknown).

    ``t_s`` (T,) [s] from the first frame; ``grf_z_N`` (T, 2) vertical force left/right
    foot [N]; ``contact`` (T, 4) bool flags used by the physics (CONTACT_NAMES order);
    ``tau_Nm`` (T, J) torques of ``tau_names`` [N m]; ``com_m`` (T, 3) world CoM [m];
    ``bos_min_m`` / ``bos_max_m`` (T, 2) world x, y extent of the base of support [m];
    ``weight_N`` body weight [N].
    """
    person_id: str
    t_s: np.ndarray
    grf_z_N: np.ndarray
    contact: np.ndarray
    tau_Nm: np.ndarray
    tau_names: list
    com_m: np.ndarray
    bos_min_m: np.ndarray
    bos_max_m: np.ndarray
    weight_N: float = float("nan")
    notes: list = field(default_factory=list)

    def __post_init__(self):
        T = len(self.t_s)
        for name, shape in (("grf_z_N", (T, 2)), ("contact", (T, 4)), ("com_m", (T, 3)),
                            ("bos_min_m", (T, 2)), ("bos_max_m", (T, 2)),
                            ("tau_Nm", (T, len(self.tau_names)))):
            if np.shape(getattr(self, name)) != shape:
                raise InputShapeError(f"ReportSeries.{name}: expected shape {shape}, "
                                      f"got {np.shape(getattr(self, name))}")


# ----------------------------------------------------------------------------- SVG
def _ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((s * mag for s in (1, 2, 2.5, 5, 10) if s * mag >= raw), default=raw)
    start = math.ceil(lo / step) * step
    return [start + i * step for i in range(int((hi - start) / step) + 1)]


class _Axes:
    """Linear mapping of data (x, y) onto an SVG panel with margins."""

    def __init__(self, x_range, y_range, width=760, height=220, left=60, right=120, top=28, bottom=36):
        self.x0, self.x1 = x_range
        self.y0, self.y1 = y_range
        if not self.x1 > self.x0:
            self.x1 = self.x0 + 1.0
        if not self.y1 > self.y0:
            self.y0, self.y1 = self.y0 - 0.5, self.y0 + 0.5
        self.w, self.h, self.l, self.r, self.t, self.b = width, height, left, right, top, bottom

    def px(self, x):
        return self.l + (np.asarray(x, float) - self.x0) / (self.x1 - self.x0) * (self.w - self.l - self.r)

    def py(self, y):
        return self.h - self.b - (np.asarray(y, float) - self.y0) / (self.y1 - self.y0) * (self.h - self.t - self.b)

    def frame(self, title: str, xlabel: str, ylabel: str) -> list[str]:
        out = [f'<rect x="{self.l}" y="{self.t}" width="{self.w - self.l - self.r}" '
               f'height="{self.h - self.t - self.b}" fill="none" stroke="#888"/>',
               f'<text x="{self.l}" y="{self.t - 10}" font-weight="bold">{html.escape(title)}</text>',
               f'<text x="{(self.l + self.w - self.r) / 2}" y="{self.h - 4}" text-anchor="middle">'
               f'{html.escape(xlabel)}</text>',
               f'<text x="14" y="{(self.t + self.h - self.b) / 2}" text-anchor="middle" '
               f'transform="rotate(-90 14 {(self.t + self.h - self.b) / 2})">{html.escape(ylabel)}</text>']
        for x in _ticks(self.x0, self.x1, 8):
            out.append(f'<text x="{self.px(x):.1f}" y="{self.h - self.b + 14}" text-anchor="middle" '
                       f'font-size="10">{x:g}</text>')
        for y in _ticks(self.y0, self.y1, 4):
            out.append(f'<line x1="{self.l}" x2="{self.w - self.r}" y1="{self.py(y):.1f}" y2="{self.py(y):.1f}" '
                       f'stroke="#eee"/><text x="{self.l - 4}" y="{self.py(y) + 3:.1f}" text-anchor="end" '
                       f'font-size="10">{y:g}</text>')
        return out

    def polyline(self, x, y, color: str, width: float = 1.5, dash: str = "") -> list[str]:
        """Polyline segments split at NaN."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        ok = np.isfinite(x) & np.isfinite(y)
        out, seg = [], []
        for i in range(len(x) + 1):
            if i < len(x) and ok[i]:
                seg.append(f"{self.px(x[i]):.1f},{self.py(y[i]):.1f}")
            elif seg:
                d = f' stroke-dasharray="{dash}"' if dash else ""
                out.append(f'<polyline fill="none" stroke="{color}" stroke-width="{width}"{d} '
                           f'points="{" ".join(seg)}"/>')
                seg = []
        return out

    def spans(self, t, mask, y_lo, y_hi, color: str, opacity: float = 0.18) -> list[str]:
        """Shaded rectangles where ``mask`` is true (between data y_lo and y_hi)."""
        t, mask = np.asarray(t, float), np.asarray(mask, bool)
        out = []
        dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
        i = 0
        while i < len(t):
            if mask[i]:
                j = i
                while j + 1 < len(t) and mask[j + 1]:
                    j += 1
                xa, xb = self.px(t[i] - dt / 2), self.px(t[j] + dt / 2)
                ya, yb = self.py(y_hi), self.py(y_lo)
                out.append(f'<rect x="{xa:.1f}" y="{ya:.1f}" width="{max(xb - xa, 0.5):.1f}" '
                           f'height="{yb - ya:.1f}" fill="{color}" fill-opacity="{opacity}"/>')
                i = j + 1
            else:
                i += 1
        return out

    def band(self, x, lo, hi, color: str, opacity: float = 0.2) -> list[str]:
        """Filled area between ``lo`` and ``hi`` (segments split at NaN)."""
        x, lo, hi = (np.asarray(a, float) for a in (x, lo, hi))
        ok = np.isfinite(x) & np.isfinite(lo) & np.isfinite(hi)
        out, idx = [], []
        for i in range(len(x) + 1):
            if i < len(x) and ok[i]:
                idx.append(i)
            elif idx:
                pts = [f"{self.px(x[k]):.1f},{self.py(hi[k]):.1f}" for k in idx] + \
                      [f"{self.px(x[k]):.1f},{self.py(lo[k]):.1f}" for k in reversed(idx)]
                out.append(f'<polygon fill="{color}" fill-opacity="{opacity}" stroke="none" '
                           f'points="{" ".join(pts)}"/>')
                idx = []
        return out

    def legend(self, items: Sequence[tuple[str, str]]) -> list[str]:
        out = []
        for k, (label, color) in enumerate(items):
            y = self.t + 12 + 16 * k
            x = self.w - self.r + 10
            out.append(f'<line x1="{x}" x2="{x + 16}" y1="{y - 4}" y2="{y - 4}" stroke="{color}" '
                       f'stroke-width="3"/><text x="{x + 20}" y="{y}" font-size="11">{html.escape(label)}</text>')
        return out


def _svg(parts: list[str], w: int, h: int) -> str:
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" '
            f'font-family="sans-serif" font-size="12">' + "".join(parts) + "</svg>")


def _range(*arrays, pad: float = 0.05) -> tuple[float, float]:
    vals = np.concatenate([np.asarray(a, float).ravel() for a in arrays]) if arrays else np.zeros(0)
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return 0.0, 1.0
    lo, hi = float(vals.min()), float(vals.max())
    d = (hi - lo) * pad or 0.5
    return lo - d, hi + d


def grf_plot(s: ReportSeries) -> str:
    """Vertical GRF per foot [N] with stance phases (any contact of that foot) shaded."""
    t = s.t_s
    extra = [s.weight_N] if math.isfinite(s.weight_N) else []
    ax = _Axes(_range(t, pad=0), _range(s.grf_z_N, np.r_[0.0, extra]))
    p = ax.frame(f"Vertical GRF per foot ({s.person_id})", "time [s]", "force [N]")
    stance_l = s.contact[:, 0] | s.contact[:, 1]
    stance_r = s.contact[:, 2] | s.contact[:, 3]
    p += ax.spans(t, stance_l, ax.y0, (ax.y0 + ax.y1) / 2, COLORS[0])
    p += ax.spans(t, stance_r, (ax.y0 + ax.y1) / 2, ax.y1, COLORS[1])
    p += ax.polyline(t, s.grf_z_N[:, 0], COLORS[0])
    p += ax.polyline(t, s.grf_z_N[:, 1], COLORS[1])
    leg = [("left foot", COLORS[0]), ("right foot", COLORS[1])]
    if extra:
        p += ax.polyline(t[[0, -1]], [s.weight_N] * 2, "#555", 1.0, "4 3")
        leg.append(("body weight", "#555"))
    p += ax.legend(leg + [("stance L (lower)", COLORS[0] + "55"), ("stance R (upper)", COLORS[1] + "55")])
    return _svg(p, ax.w, ax.h)


def torque_plot(s: ReportSeries) -> str:
    """Joint torques [N m] of the hips, knees and ankles (flexion)."""
    ax = _Axes(_range(s.t_s, pad=0), _range(s.tau_Nm))
    p = ax.frame(f"Joint torques ({s.person_id})", "time [s]", "torque [N m]")
    leg = []
    for j, name in enumerate(s.tau_names):
        c = COLORS[j % len(COLORS)]
        p += ax.polyline(s.t_s, s.tau_Nm[:, j], c, 1.3, "" if name.startswith("l_") else "5 2")
        leg.append((name, c))
    p += ax.legend(leg)
    return _svg(p, ax.w, ax.h)


def contact_plot(s: ReportSeries) -> str:
    """Contact timeline: one row per contact point, filled where in contact."""
    ax = _Axes(_range(s.t_s, pad=0), (0.0, 4.0), height=150)
    p = ax.frame(f"Contacts ({s.person_id})", "time [s]", "")
    for k, name in enumerate(CONTACT_NAMES):
        row = 3 - k
        p += ax.spans(s.t_s, s.contact[:, k], row + 0.1, row + 0.9, COLORS[k], 0.8)
        p.append(f'<text x="{ax.w - ax.r + 8}" y="{ax.py(row + 0.5) + 4:.1f}" font-size="11">{name}</text>')
    return _svg(p, ax.w, ax.h)


def com_plot(s: ReportSeries, axis: int) -> str:
    """CoM world x (axis 0) or y (1) [m] against the base-of-support extent on that axis."""
    name = "xy"[axis]
    ax = _Axes(_range(s.t_s, pad=0), _range(s.com_m[:, axis], s.bos_min_m[:, axis], s.bos_max_m[:, axis]))
    p = ax.frame(f"CoM vs base of support, world {name} ({s.person_id})", "time [s]", f"{name} [m]")
    p += ax.band(s.t_s, s.bos_min_m[:, axis], s.bos_max_m[:, axis], COLORS[2], 0.3)
    p += ax.polyline(s.t_s, s.com_m[:, axis], COLORS[4], 1.8)
    p += ax.legend([("CoM", COLORS[4]), ("base of support", COLORS[2])])
    return _svg(p, ax.w, ax.h)


def _table(rows: Mapping[str, object]) -> str:
    def fmt(v):
        if isinstance(v, float):
            return "n/a" if not math.isfinite(v) else f"{v:.4g}"
        if isinstance(v, dict):
            return html.escape(", ".join(f"{k}: {fmt(x)}" for k, x in v.items()) or "-")
        return html.escape(str(v))
    return "<table>" + "".join(f"<tr><th>{html.escape(str(k))}</th><td>{fmt(v)}</td></tr>"
                               for k, v in rows.items()) + "</table>"


def write_html_report(path, series: Sequence[ReportSeries], title: str,
                      summary: Optional[Mapping[str, object]] = None,
                      accuracy: Optional[Mapping[str, object]] = None) -> Path:
    """Write the report to ``path`` (a single HTML file, plots inline); returns the path."""
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif;margin:20px} th{text-align:left;padding-right:12px}"
             " td,th{font-size:13px;vertical-align:top} svg{display:block;margin:8px 0}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>"]
    if summary:
        parts += ["<h2>Processing</h2>", _table(summary)]
    if accuracy:
        parts += ["<h2>Accuracy against ground truth</h2>", _table(accuracy)]
    if not series:
        parts.append("<p>No person was processed: nothing to plot.</p>")
    for s in series:
        parts.append(f"<h2>Person {html.escape(s.person_id)} ({len(s.t_s)} frames)</h2>")
        for note in s.notes:
            parts.append(f"<p>{html.escape(note)}</p>")
        parts += [grf_plot(s), torque_plot(s), contact_plot(s), com_plot(s, 0), com_plot(s, 1)]
    parts.append("</body></html>")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("\n".join(parts), encoding="utf-8")
    return p
