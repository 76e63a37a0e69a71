"""Error vectors: their magnification (the 95th percentile drawn ``VECTOR_FRACTION`` of the framing box's diagonal
long), their colours (green 0 … red at the 95th percentile) and the legend in mm."""

from __future__ import annotations

import numpy as np

from kinematics.transforms import Array

VECTOR_FRACTION = 0.04
"""On-screen length of the 95th-percentile error vector, as a fraction of the framing box's diagonal."""
MAX_VECTORS = 3000
"""Error vectors drawn at most: above it every k-th reading is drawn (the scale, colours and legend from all)."""
LEGEND_STOPS = ((0.0, (0, 170, 60)), (0.5, (240, 200, 0)), (1.0, (215, 25, 28)))
"""Colour map of the error magnitude, 0 … the 95th percentile: (fraction, RGB)."""


def vector_magnification(err_norm: Array, box_diagonal: float, fraction: float = VECTOR_FRACTION) -> float:
    """Magnification that draws the 95th-percentile error ``fraction`` of ``box_diagonal`` long (1 if no error)."""
    e = np.asarray(err_norm, dtype=float)
    e = e[np.isfinite(e)]
    p95 = float(np.percentile(e, 95)) if e.size else 0.0
    return fraction * box_diagonal / p95 if p95 > 0 else 1.0


def error_colors(err_norm: Array, top: float) -> np.ndarray:
    """RGB (N, 3) uint8 of each error on the legend's map, 0 … ``top`` (beyond: the last colour)."""
    t = np.clip(np.asarray(err_norm, dtype=float) / max(top, 1e-12), 0.0, 1.0)
    xs = [s for s, _ in LEGEND_STOPS]
    rgb = np.array([c for _, c in LEGEND_STOPS], dtype=float)
    return np.stack([np.interp(t, xs, rgb[:, i]) for i in range(3)], axis=-1).round().astype(np.uint8)


def legend(top_mm: float, n: int = 5) -> list[dict]:
    """Legend stops: error [mm] and its colour (``#rrggbb``) from 0 to ``top_mm``."""
    v = np.linspace(0.0, top_mm, n)
    return [{"mm": float(x), "color": "#" + "".join(f"{int(c):02x}" for c in col)}
            for x, col in zip(v, error_colors(v, top_mm), strict=True)]


def thinned(n: int, limit: int = MAX_VECTORS) -> np.ndarray:
    """Indices of the readings whose vectors are drawn: all up to ``limit``, else an even stride of at most it."""
    if n <= limit:
        return np.arange(n)
    return np.arange(0, n, -(-n // limit))


def thinned_note(v: dict) -> str:
    """'; N of M vectors drawn (one reading in k)' when the vectors were thinned, else ''."""
    if v.get("shown", v["count"]) >= v["count"]:
        return ""
    return f"; {v['shown']} of {v['count']} vectors drawn (one reading in {-(-v['count'] // v['shown'])})"


def legend_markup(v: dict) -> str:
    """The colour legend of drawn error vectors (``Scene.vectors``) as HTML: the map, its ticks in mm, the scale."""
    stops = ", ".join(f"{s['color']} {100 * k / (len(v['legend']) - 1):.0f}%" for k, s in enumerate(v["legend"]))
    ticks = "".join(f"<span>{s['mm']:.3g}</span>" for s in v["legend"])
    return (
        f'<div style="font:12px sans-serif;padding:2px 4px">error [mm], {v["model"]} model, ×{v["magnification"]:.0f}'
        f'<div style="height:10px;background:linear-gradient(90deg,{stops});border-radius:2px;margin:3px 0"></div>'
        f'<div style="display:flex;justify-content:space-between">{ticks}</div>'
        f'<div style="color:#666">red: ≥ 95th percentile ({v["p95_mm"]:.3g} mm), max {v["max_mm"]:.3g} mm'
        f'{thinned_note(v)}</div>'
        "</div>")


SIGMA_COLORS = ((0, 170, 60), (240, 170, 0), (215, 25, 28))
"""Green, amber, red: a compensated target's σ within the first band, the second, beyond."""


def sigma_colors(sigma_mm: Array, bands_mm: list[float]) -> np.ndarray:
    """RGB (N, 3) uint8 of each σ [mm] on the three-colour scale of ``bands_mm`` ([green ≤, amber ≤])."""
    band = np.searchsorted(np.asarray(bands_mm, dtype=float), np.asarray(sigma_mm, dtype=float), side="left")
    return np.array(SIGMA_COLORS, dtype=np.uint8)[np.minimum(band, 2)]
