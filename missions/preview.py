"""The plan's picture: river, path by role, L-Cover clusters, v_s and end, scale, north, metrics."""

from __future__ import annotations

import io
import math
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from missions.geo import FloatArray

ROLE_STYLE = {
    "survey": {"color": "#1f4e9c", "lw": 0.8, "ls": "-"},
    "turn": {"color": "#f08c00", "lw": 0.8, "ls": "-"},
    "transit": {"color": "#d62728", "lw": 0.9, "ls": "--"},
}
CLUSTER_COLOURS = ("#9ecae1", "#c7e9c0", "#fdd0a2", "#dadaeb")


def _nice(x: float) -> float:
    e = 10 ** math.floor(math.log10(x))
    for m in (1, 2, 5, 10):
        if m * e >= x:
            return float(m * e)
    return float(10 * e)


def render_png(water: Polygon, pts: FloatArray, roles: list[str], *, start: tuple[float, float],
               title: str, caption: str, clusters: list[Any] | None = None,
               cluster_polys: list[tuple[Polygon, int]] | None = None) -> bytes:
    """A PNG (bytes) of the plan in local metres (x east, y north)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MPath

    x0, y0, x1, y1 = water.bounds
    w, h = x1 - x0, y1 - y0
    aspect = h / max(w, 1e-9)
    fig_w = 12.0
    fig_h = float(np.clip(fig_w * aspect, 4.0, 14.0)) + 1.4
    fig, ax = plt.subplots(figsize=(fig_w, fig_h), dpi=130)
    fig.subplots_adjust(left=0.04, right=0.98, top=0.94, bottom=1.1 / fig_h)

    def patch(poly: Polygon, **kw: Any) -> PathPatch:
        verts, codes = [], []
        for ring in shapely.get_rings(poly):
            xy = shapely.get_coordinates(ring)
            verts.extend(xy.tolist())
            codes.extend([MPath.MOVETO] + [MPath.LINETO] * (len(xy) - 2) + [MPath.CLOSEPOLY])
        return PathPatch(MPath(verts, codes), **kw)

    ax.add_patch(patch(water, facecolor="#d6ecfa", edgecolor="#5b8db8", lw=0.5, zorder=1))
    if cluster_polys:
        for k, (poly, n) in enumerate(cluster_polys):
            for part in shapely.get_parts(poly):
                if isinstance(part, Polygon) and not part.is_empty:
                    ax.add_patch(patch(part, facecolor=CLUSTER_COLOURS[k % len(CLUSTER_COLOURS)],
                                       edgecolor="none", alpha=0.8, zorder=2))
            c = poly.representative_point() if not poly.is_empty else None
            if c is not None and len(cluster_polys) <= 60:
                ax.text(c.x, c.y, f"{n}", fontsize=6, color="#333", ha="center", va="center", zorder=6)
    # Path coloured by the role of each leg.
    for role, st in ROLE_STYLE.items():
        segs = [np.vstack([pts[k - 1], pts[k]]) for k in range(1, len(pts)) if roles[k] == role]
        if segs:
            from matplotlib.collections import LineCollection

            ax.add_collection(LineCollection(segs, colors=st["color"], linewidths=st["lw"],
                                             linestyles=st["ls"], zorder=4, label=role))
    ax.plot(*start, marker="o", ms=8, color="#2ca02c", mec="k", zorder=7, ls="none", label="v_s (start)")
    ax.plot(pts[-1, 0], pts[-1, 1], marker="s", ms=8, color="#d62728", mec="k", zorder=7, ls="none", label="end")
    pad = 0.03 * max(w, h)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    # Scale bar: a round length near a fifth of the view, bottom left.
    bar = _nice(max(w, h) / 6.0)
    bx, by = x0, y0 - pad * 0.5
    ax.plot([bx, bx + bar], [by, by], color="k", lw=3, solid_capstyle="butt", zorder=8)
    ax.text(bx + bar / 2, by + pad * 0.25, f"{bar:g} m" if bar < 1000 else f"{bar / 1000:g} km",
            ha="center", va="bottom", fontsize=8, zorder=8)
    # North arrow: the local frame is transverse Mercator about the reach centre, y = north.
    nx, ny = x1 + pad * 0.3, y1 - pad * 0.2
    ax.annotate("N", xy=(nx, ny), xytext=(nx, ny - 2.5 * pad), ha="center", va="center", fontsize=10,
                fontweight="bold", arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 1.5}, zorder=8)
    ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
    ax.set_title(title, fontsize=10)
    fig.text(0.5, 0.012, caption, ha="center", va="bottom", fontsize=8, family="monospace", wrap=True)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def cluster_regions(water: Polygon, centreline: Any, clusters: list[Any], half_width_m: float) -> list[tuple[Polygon, int]]:
    """Each L-Cover cluster as the water within its stretch of the centreline."""
    out = []
    for c in clusters:
        piece = shapely.ops.substring(centreline, c.u0_m, c.u1_m) if hasattr(shapely, "ops") else None
        if piece is None:
            from shapely.ops import substring

            piece = substring(centreline, c.u0_m, c.u1_m)
        region = shapely.intersection(piece.buffer(half_width_m, cap_style="flat"), water)
        out.append((region, c.passes))
    return out


def caption_text(pattern: str, spacing_m: float, m: dict[str, Any]) -> str:
    return (f"{pattern}  s={spacing_m:g} m  |  covered {m['covered_area_pct']:.1f}% of water, "
            f"{m['covered_reachable_pct']:.1f}% of reachable  |  return {m['return_path_pct']:.1f}%  |  "
            f"path {m['path_length_m'] / 1000:.2f} km (survey {m['survey_length_m'] / 1000:.2f}, "
            f"transit {m['transit_length_m'] / 1000:.2f})\n"
            f"turns>30°: {m['turns_over_30deg']}  total turning {m['total_turning_deg']:.0f}°  |  "
            f"segments mean {m['segment_length_mean_m']:.1f} m, SD {m['segment_length_sd_m']:.1f} m, "
            f"max {m['segment_length_max_m']:.1f} m  |  {m['waypoints']} waypoints")
