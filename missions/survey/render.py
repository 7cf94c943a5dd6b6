"""Pictures: the depth map (depth and uncertainty) and the coverage overlay."""

from __future__ import annotations

import io
from typing import TYPE_CHECKING, Any

import numpy as np
from shapely.geometry.base import BaseGeometry

from missions.survey.depthmap import DepthMap, water_polygon_xy

if TYPE_CHECKING:
    from missions.survey.coverage import CoverageReport
    from missions.survey.fill import FillRoute


def _figure(width_m: float, height_m: float, panels: int) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    aspect = height_m / max(width_m, 1e-9)
    side_by_side = aspect > 0.8
    w = 13.0 if side_by_side else 10.0
    h = (w / panels if side_by_side else w) * min(max(aspect, 0.25), 2.0) * (1 if side_by_side else panels)
    fig, axes = plt.subplots(
        1 if side_by_side else panels, panels if side_by_side else 1, figsize=(w, max(h, 3.5) + 0.8),
        squeeze=False, constrained_layout=True,
    )
    return fig, list(axes.ravel())


def _outline(ax: Any, water: BaseGeometry, x0: float, y0: float) -> None:
    for poly in water_polygon_xy(water):
        for ring in [poly.exterior, *poly.interiors]:
            c = np.asarray(ring.coords)
            ax.plot(c[:, 0] - x0, c[:, 1] - y0, color="0.25", lw=0.8)


def _track(ax: Any, track: BaseGeometry, x0: float, y0: float, **kw: Any) -> None:
    for line in getattr(track, "geoms", [track]):
        c = np.asarray(line.coords)
        if len(c):
            ax.plot(c[:, 0] - x0, c[:, 1] - y0, **kw)


def _png(fig: Any) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def depth_png(dm: DepthMap, title: str) -> bytes:
    """Depth with contours and the track, and the 2-sigma uncertainty, each with a colour bar."""
    spec = dm.grid.spec
    minx, miny, maxx, maxy = dm.water_xy.bounds
    fig, (ax_d, ax_s) = _figure(maxx - minx, maxy - miny, 2)
    half = spec.resolution_m / 2
    extent = (
        spec.x0_m - half - minx,
        spec.x0_m + (spec.nx - 1) * spec.resolution_m + half - minx,
        spec.y0_m - (spec.ny - 1) * spec.resolution_m - half - miny,
        spec.y0_m + half - miny,
    )
    depth = np.ma.masked_invalid(dm.grid.depth_m)
    im = ax_d.imshow(depth, extent=extent, origin="upper", cmap="viridis_r", interpolation="nearest")
    fig.colorbar(im, ax=ax_d, label="depth below surface (m)", shrink=0.85)
    if depth.count() > 4 and float(depth.max() - depth.min()) > 0:
        gx, gy = spec.centres()
        step = _contour_step(float(depth.max() - depth.min()))
        levels = np.arange(np.ceil(depth.min() / step) * step, depth.max(), step)
        if len(levels):
            cs = ax_d.contour(gx - minx, gy - miny, depth, levels=levels, colors="k", linewidths=0.5)
            ax_d.clabel(cs, fmt="%g", fontsize=7)
    _track(ax_d, dm.track_xy, minx, miny, color="white", lw=0.5, alpha=0.8)
    _outline(ax_d, dm.water_xy, minx, miny)
    ax_d.set_title(f"{title}: depth (contours every {_contour_step(float(np.ptp(depth.compressed())) if depth.count() else 1.0):g} m, track in white)")
    im2 = ax_s.imshow(
        np.ma.masked_invalid(2 * dm.grid.sigma_m), extent=extent, origin="upper", cmap="magma_r",
        interpolation="nearest",
    )
    fig.colorbar(im2, ax=ax_s, label="uncertainty, 2 sigma (m)", shrink=0.85)
    _outline(ax_s, dm.water_xy, minx, miny)
    ax_s.set_title("uncertainty (95 % half-width)")
    for ax in (ax_d, ax_s):
        ax.set_aspect("equal")
        ax.set_xlabel(f"east (m) from {minx:.0f} E, EPSG:{dm.frame.epsg}")
        ax.set_ylabel(f"north (m) from {miny:.0f} N")
    return _png(fig)


def _contour_step(span_m: float) -> float:
    for step in (0.1, 0.2, 0.25, 0.5, 1.0, 2.0, 2.5, 5.0, 10.0):
        if span_m / step <= 12:
            return step
    return 20.0


def coverage_png(report: CoverageReport, title: str, route: FillRoute | None = None) -> bytes:
    """Water, planned swath, achieved coverage, gaps and the lines flown with the sonar off."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    minx, miny, maxx, maxy = report.water_xy.bounds
    fig, (ax,) = _figure(maxx - minx, maxy - miny, 1)

    def fill(geom: BaseGeometry, **kw: Any) -> None:
        from matplotlib.patches import PathPatch
        from matplotlib.path import Path as MplPath

        for poly in water_polygon_xy(geom):
            if poly.is_empty:  # no gap at all (a complete run): nothing to draw
                continue
            rings = [np.asarray(poly.exterior.coords)] + [np.asarray(h.coords) for h in poly.interiors]
            verts = np.concatenate([r - (minx, miny) for r in rings])
            codes = np.concatenate(
                [[MplPath.MOVETO] + [MplPath.LINETO] * (len(r) - 2) + [MplPath.CLOSEPOLY] for r in rings]
            )
            ax.add_patch(PathPatch(MplPath(verts, codes), lw=0, **kw))

    fill(report.water_xy, color="#dbe9f6")
    if report.planned_xy is not None:
        fill(report.planned_xy, color="#b0c4de")
    fill(report.achieved_xy, color="#5cb85c", alpha=0.85)
    fill(report.gaps_xy, color="#d9534f")
    _track(ax, report.track_xy, minx, miny, color="0.3", lw=0.4)
    for i, gap in enumerate(report.gaps):
        ax.annotate(
            f"gap {i + 1}: {gap.area_m2:.0f} m²", (gap.label_xy[0] - minx, gap.label_xy[1] - miny),
            fontsize=8, color="#7a1f1c", ha="center", va="bottom",
            bbox={"boxstyle": "round", "fc": "white", "ec": "#7a1f1c", "alpha": 0.8},
        )
    for line in report.lines:
        if line.status == "sonar_off" and line.geometry_xy is not None:
            c = np.asarray(line.geometry_xy.coords)
            ax.plot(c[:, 0] - minx, c[:, 1] - miny, color="#7a1f1c", ls="--", lw=1.2)
    extra = []
    if route is not None:
        path = np.vstack([np.asarray(route.start_xy)[None, :], route.xy]) - (minx, miny)
        ax.plot(path[:, 0], path[:, 1], color="#f0ad4e", lw=1.4)
        ax.plot(*path[0], marker="o", color="#f0ad4e", ms=7)
        extra.append(Line2D([], [], color="#f0ad4e", lw=1.4, marker="o", label="gap route from start"))
    _outline(ax, report.water_xy, minx, miny)
    ax.set_aspect("equal")
    ax.set_xlabel(f"east (m) from {minx:.0f} E, EPSG:{report.frame.epsg}")
    ax.set_ylabel(f"north (m) from {miny:.0f} N")
    pct = f"{report.achieved_pct_of_water:.1f} % of the water"
    if report.achieved_pct_of_planned is not None:
        pct += f", {report.achieved_pct_of_planned:.1f} % of the plan's swath"
    ax.set_title(f"{title}: sounded {pct}")
    ax.legend(
        handles=[
            Patch(color="#b0c4de", label="planned swath"),
            Patch(color="#5cb85c", label="sounded (valid depth)"),
            Patch(color="#d9534f", label="gap"),
            Line2D([], [], color="0.3", lw=0.6, label="track"),
            Line2D([], [], color="#7a1f1c", ls="--", label="line flown, sonar off"),
            *extra,
        ],
        loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=6, fontsize=8, frameon=False,
    )
    return _png(fig)
