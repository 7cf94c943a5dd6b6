"""The plan's picture: river, path by role, L-Cover clusters, v_s and end, scale, north, metrics."""

from __future__ import annotations

import io
import math
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.ops import substring

from missions.river.geo import FloatArray

ROLE_STYLE: dict[str, dict[str, Any]] = {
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
               cluster_polys: list[tuple[Polygon, int]] | None = None,
               detail_centre: tuple[float, float] | None = None, detail_size_m: float | None = None) -> bytes:
    """A PNG (bytes) of the plan in local metres (x east, y north): overview and a detail."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x0, y0, x1, y1 = water.bounds
    w, h = x1 - x0, y1 - y0
    fig = plt.figure(figsize=(12.0, 12.0), dpi=120)
    ax = fig.add_axes((0.03, 0.56, 0.94, 0.38))
    dx = fig.add_axes((0.03, 0.09, 0.94, 0.44))
    size = detail_size_m or min(max(w, h), 1200.0)
    cx, cy = detail_centre or ((x0 + x1) / 2, (y0 + y1) / 2)
    views = [(ax, (x0, y0, x1, y1), 0.03 * max(w, h)),
             (dx, (cx - size * 1.1, cy - size / 2, cx + size * 1.1, cy + size / 2), 0.0)]
    for k, (a, (vx0, vy0, vx1, vy1), pad) in enumerate(views):
        _draw(a, water, pts, roles, start, cluster_polys, detail=k == 1)
        a.set_xlim(vx0 - pad, vx1 + pad)
        a.set_ylim(vy0 - pad, vy1 + pad)
        a.set_aspect("equal", adjustable="box")
        a.set_xticks([])
        a.set_yticks([])
        _scale_and_north(a)
    ax.add_patch(matplotlib.patches.Rectangle((views[1][1][0], views[1][1][1]), 2.2 * size, size,
                                              fill=False, ec="k", lw=0.8, ls=":", zorder=9))
    ax.set_title(title, fontsize=10)
    dx.set_title("detail (dotted box above)", fontsize=9)
    dx.legend(loc="lower right", fontsize=8, framealpha=0.9)
    fig.text(0.5, 0.015, caption, ha="center", va="bottom", fontsize=8.5, family="monospace")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def _draw(ax: Any, water: Polygon, pts: FloatArray, roles: list[str], start: tuple[float, float],
          cluster_polys: list[tuple[Polygon, int]] | None, detail: bool) -> None:
    from matplotlib.collections import LineCollection
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MPath

    def patch(poly: Polygon, **kw: Any) -> PathPatch:
        verts, codes = [], []
        for ring in shapely.get_rings(poly):
            xy = shapely.get_coordinates(ring)
            verts.extend(xy.tolist())
            codes.extend([MPath.MOVETO] + [MPath.LINETO] * (len(xy) - 2) + [MPath.CLOSEPOLY])
        return PathPatch(MPath(verts, codes), **kw)

    ax.add_patch(patch(water, facecolor="#d6ecfa", edgecolor="#5b8db8", lw=0.6, zorder=1))
    if cluster_polys:
        for k, (poly, n) in enumerate(cluster_polys):
            for part in shapely.get_parts(poly):
                if isinstance(part, Polygon) and not part.is_empty:
                    ax.add_patch(patch(part, facecolor=CLUSTER_COLOURS[k % len(CLUSTER_COLOURS)],
                                       edgecolor="none", alpha=0.9, zorder=2))
            if detail and not poly.is_empty:
                c = poly.representative_point()
                ax.text(c.x, c.y, f"{n} passes", fontsize=7, color="#222", ha="center", va="center",
                        zorder=6, bbox={"fc": "white", "alpha": 0.6, "lw": 0, "pad": 1}, clip_on=True)
    scale = 1.6 if detail else 1.0
    for role, st in ROLE_STYLE.items():
        segs = [np.vstack([pts[k - 1], pts[k]]) for k in range(1, len(pts)) if roles[k] == role]
        if segs:
            ax.add_collection(LineCollection(segs, colors=st["color"], linewidths=st["lw"] * scale,
                                             linestyles=st["ls"], zorder=4, label=role))
    ax.plot(*start, marker="o", ms=9, color="#2ca02c", mec="k", zorder=7, ls="none", label="v_s (start)")
    ax.plot(pts[-1, 0], pts[-1, 1], marker="s", ms=9, color="#d62728", mec="k", zorder=7, ls="none", label="end")


def _scale_and_north(ax: Any) -> None:
    vx0, vx1 = ax.get_xlim()
    vy0, vy1 = ax.get_ylim()
    span = vx1 - vx0
    bar = _nice(span / 8.0)
    bx, by = vx0 + 0.03 * span, vy0 + 0.06 * (vy1 - vy0)
    ax.plot([bx, bx + bar], [by, by], color="k", lw=3, solid_capstyle="butt", zorder=10)
    ax.text(bx + bar / 2, by + 0.02 * (vy1 - vy0), f"{bar:g} m" if bar < 1000 else f"{bar / 1000:g} km",
            ha="center", va="bottom", fontsize=8, zorder=10)
    # North arrow: the local frame is transverse Mercator about the reach centre, y = north.
    ax.annotate("N", xy=(0.975, 0.95), xytext=(0.975, 0.78), xycoords="axes fraction", ha="center",
                va="center", fontsize=10, fontweight="bold",
                arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 1.5}, zorder=10)


def cluster_regions(water: Polygon, centreline: Any, clusters: list[Any], half_width_m: float) -> list[tuple[Polygon, int]]:
    """Each L-Cover cluster as the water within its stretch of the centreline."""
    out = []
    for c in clusters:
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


def detail_window(water: Polygon, width_m: float) -> tuple[tuple[float, float], float]:
    """Where the detail panel looks: the largest island (or the reach's middle), ~15 widths tall."""
    size = float(np.clip(8.0 * width_m, 150.0, 2500.0))
    holes = [Polygon(r) for r in water.interiors]
    if holes:
        c = max(holes, key=lambda p: p.area).centroid
    else:
        c = water.exterior.interpolate(0.25, normalized=True)
    return (float(c.x), float(c.y)), size
