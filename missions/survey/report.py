"""The survey's product picture and its one-file HTML report (``riverine survey report``).

The report is self-contained (maps as embedded PNGs, no script, no external link):
the S-44 table with the share of nodes meeting each order and the single-beam
statement, the crossline statistics, every correction with its values, the TPU
components, the rejected soundings with their reasons, the logs and the boat's setup.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from missions.survey.process import Product
from missions.survey.qc import Crossing
from missions.survey.s44 import ORDERS


def product_png(prod: Product, title: str, crossings: Sequence[Crossing] = ()) -> bytes:
    """Bed elevation (with the track), TVU95 and the S-44 order per node — side by side,
    or one above the other for a reach much wider than tall — and, given the crossline
    check's ``crossings``, their differences against the TVU allowed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap

    from missions.survey.render import _png

    spec: Any = prod.spec
    x0 = spec.x0_m - spec.resolution_m / 2
    y1 = spec.y0_m + spec.resolution_m / 2
    ext = (0.0, spec.nx * spec.resolution_m, -spec.ny * spec.resolution_m, 0.0)
    w = spec.nx * spec.resolution_m
    h = spec.ny * spec.resolution_m
    aspect = h / max(w, 1.0)
    n = 4 if crossings else 3
    if aspect < 0.6:  # a reach along the x axis: full-width panels, one above the other
        fig, ax_ = plt.subplots(n, 1, figsize=(11, n * max(2.5, min(6.0, 9.5 * aspect + 1.0))))
    else:
        fig, ax_ = plt.subplots(1, n, figsize=(5 * n, max(3.0, min(10.0, 5.0 * aspect + 1.5))))
    axes = list(ax_)
    fin = np.isfinite(prod.elevation_m)
    vmin = float(np.nanmin(prod.elevation_m)) if fin.any() else None
    vmax = float(np.nanmax(prod.elevation_m)) if fin.any() else None
    if prod.interpolated_m is not None:  # between the lines: interpolation, not the product
        axes[0].imshow(prod.interpolated_m, extent=ext, cmap="viridis", interpolation="nearest",
                       alpha=0.3, vmin=vmin, vmax=vmax)
    im = axes[0].imshow(prod.elevation_m, extent=ext, cmap="viridis", interpolation="nearest",
                        vmin=vmin, vmax=vmax)
    fig.colorbar(im, ax=axes[0], shrink=0.8, label=f"bed elevation (m, {prod.processed.options.datum_label})")
    tr: Any = prod.track_xy
    for g in getattr(tr, "geoms", []):
        c = np.asarray(g.coords)
        axes[0].plot(c[:, 0] - x0, c[:, 1] - y1, color="k", lw=0.3, alpha=0.5)
    axes[0].set_title(f"bed elevation (nodes within {prod.support_m:g} m of a sounding;\nfaded: "
                      "interpolated, not in the product)", fontsize=9)
    im = axes[1].imshow(prod.tvu95_m, extent=ext, cmap="magma_r", interpolation="nearest")
    fig.colorbar(im, ax=axes[1], shrink=0.8, label="TVU 95 % (m)")
    axes[1].set_title("total vertical uncertainty (95 %)")
    cls = prod.order_index.astype(float)
    cls[~np.isfinite(prod.elevation_m)] = np.nan
    cmap = ListedColormap(["#1a9850", "#91cf60", "#d9ef8b", "#fee08b", "#fc8d59", "#d73027"])
    norm = BoundaryNorm(np.arange(-0.5, len(ORDERS) + 1.0, 1.0), cmap.N)
    im = axes[2].imshow(cls, extent=ext, cmap=cmap, norm=norm, interpolation="nearest")
    cb = fig.colorbar(im, ax=axes[2], shrink=0.8, ticks=range(len(ORDERS) + 1))
    cb.ax.set_yticklabels([o.name for o in ORDERS] + ["none"])
    axes[2].set_title("S-44 order met (uncertainty only)")
    if crossings:
        ok = [c for c in crossings if c.within]
        bad = [c for c in crossings if not c.within]
        for group, colour, label in ((ok, "#1a9850", "within"), (bad, "#d73027", "outside")):
            if group:
                axes[2].plot([c.x - x0 for c in group], [c.y - y1 for c in group], "o", mfc="none",
                             mec=colour, ms=8, mew=1.5, label=f"crossing, {label} TVU")
        axes[2].legend(loc="lower right", fontsize=7)
    for ax in axes[:3]:
        ax.set_xlabel("m")
        ax.set_aspect("equal")
    if crossings:
        ax = axes[3]
        d = np.array([c.depth_m for c in crossings])
        diff = np.array([c.difference_m for c in crossings])
        allowed = np.array([c.allowed_m for c in crossings])
        order = np.argsort(d)
        ax.fill_between(d[order], -allowed[order], allowed[order], color="#91cf60", alpha=0.35,
                        label="TVU allowed")
        inside = np.abs(diff) <= allowed
        ax.plot(d[inside], diff[inside], "o", color="#1a9850", label="within")
        if (~inside).any():
            ax.plot(d[~inside], diff[~inside], "o", color="#d73027", label="outside")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_xlabel("depth below the surface at the crossing (m)")
        ax.set_ylabel("later - earlier pass (m)")
        ax.set_title(f"crosslines: {int(inside.sum())} of {len(crossings)} crossings within the TVU allowed")
        ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return _png(fig)


def _table(rows: list[list[str]], head: list[str]) -> str:
    out = ["<table><thead><tr>", *(f"<th>{html.escape(h)}</th>" for h in head), "</tr></thead><tbody>"]
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict | list):
        return json.dumps(v, default=str)
    return str(v)


def html_report(prod: Product, *, crossings: dict[str, object], png: bytes, logs: list[str],
                config: dict[str, str] | None = None, extra: dict[str, object] | None = None) -> bytes:
    pr = prod.processed
    s44 = prod.s44
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    img = base64.b64encode(png).decode()
    parts = [
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">",
        "<title>Riverine survey report</title><style>",
        "body{font-family:sans-serif;margin:2em;max-width:80em}table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #999;padding:.25em .6em;text-align:left}th{background:#eee}"
        ".warn{color:#a40}img{max-width:100%}",
        "</style></head><body>",
        "<h1>Survey report</h1>",
        f"<p>Made {html.escape(now)} by riverine survey report. Vertical datum: "
        f"<b>{html.escape(pr.options.datum_label)}</b>; horizontal: EPSG:{pr.frame.epsg} ({html.escape(pr.frame.name)}).</p>",
        "<h2>Maps</h2>",
        f'<img alt="bed elevation, TVU and S-44 order" src="data:image/png;base64,{img}">',
        "<h2>IHO S-44 (6th edition, 2020) Table 1</h2>",
        f"<p><b>{html.escape(str(s44['statement']))}</b></p>",
        _table([[str(t["order"]), f"{t['tvu_a_m']:g}", f"{t['tvu_b']:g}", f"{t['thu_m']:g} m + {t['thu_pct_depth']:g} % d",
                 str(t["feature_detection"]), str(t["coverage"]),
                 f"{dict(s44['pct_meeting'])[t['order']]:.1f} %"]  # type: ignore[call-overload]
                for t in s44["table"]],  # type: ignore[attr-defined]
               ["order", "TVU a (m)", "TVU b", "THU", "feature detection", "coverage", "nodes meeting its TVU and THU"]),
        f"<p>Nodes: {s44['nodes']}. Order met by every node: <b>{s44['order_met_by_all_nodes']}</b>; "
        f"by 95 % of nodes: <b>{s44['order_met_by_95pct_of_nodes']}</b>; a single-beam survey may claim: "
        f"<b>{s44['single_beam_survey_order']}</b>.</p>",
        "<h2>Crosslines</h2>",
        _table([[k, _fmt(v)] for k, v in crossings.items()], ["statistic", "value"]),
        "<h2>Corrections applied</h2><ol>",
        *(f"<li>{html.escape(s)}</li>" for s in prod.lineage),
        "</ol>",
        _table([[k, _fmt(v)] for k, v in pr.corrections.items()], ["correction", "values"]),
        "<h2>Uncertainty components (median 1σ per sounding, m)</h2>",
        _table([[k, f"{v:.4f}"] for k, v in pr.tpu.summary()["vertical"].items()], ["vertical", "σ (m)"]),
        _table([[k, f"{v:.4f}"] for k, v in pr.tpu.summary()["horizontal"].items()], ["horizontal (per axis)", "σ (m)"]),
        _table([[k, _fmt(v)] for k, v in pr.options.tpu.to_dict().items()], ["TPU parameter", "value"]),
        f"<p>Soundings: {pr.corrected.n}; median TVU95 {float(np.median(pr.tpu.tvu95_m)):.3f} m, "
        f"median THU95 {float(np.median(pr.tpu.thu95_m)):.3f} m.</p>",
        f"<h2>Rejected soundings ({len(pr.rejections)})</h2>",
        _table([[str(r.index), _dt.datetime.fromtimestamp(r.t_ns / 1e9, _dt.UTC).isoformat(timespec="milliseconds"),
                 f"{r.value_m:.3f}", r.reason] for r in pr.rejections[:500]],
               ["sounding", "time (UTC)", "value (m)", "reason"]),
        "<p>(first 500 listed; all in <code>--json</code>)</p>" if len(pr.rejections) > 500 else "",
        "<h2>Warnings</h2>",
        "<ul>" + "".join(f'<li class="warn">{html.escape(w)}</li>' for w in pr.warnings) + "</ul>" if pr.warnings else "<p>none</p>",
        "<h2>Logs and configuration</h2><ul>",
        *(f"<li><code>{html.escape(p)}</code></li>" for p in logs),
        "</ul>",
        _table([[k, v] for k, v in (config or {}).items()], ["riverine.survey_setup", "value"]),
        _table([[k, _fmt(v)] for k, v in (extra or {}).items()], ["item", "value"]) if extra else "",
        "</body></html>\n",
    ]
    return "".join(parts).encode("utf-8")
