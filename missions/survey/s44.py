"""IHO S-44 6th edition (2020), Table 1: the survey orders' uncertainty limits.

``TVU_max(d) = sqrt(a² + (b·d)²)`` at 95 %, ``THU_max(d) = c + k·d`` at 95 %, d the
depth in metres. A node (or a survey) meets an order when its TVU95 and THU95 are
both within that order's limits at its depth; its class is the highest order met.

Single-beam cannot claim the rest of Table 1: feature detection (cubic features of
0.5 m, 1 m or 2 m for Exclusive, Special and 1a) needs full bathymetric coverage
(200 % / 100 % / 100 %), which lines of single-beam soundings do not give — only
the bed under each line is measured. A single-beam survey can at most be Order 1b
or 2 as a survey (bathymetric coverage 5 %, no feature detection); the order met by
the uncertainties is stated alongside, never as the survey's order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Order:
    name: str
    a_m: float
    b: float
    thu_c_m: float
    thu_k: float
    feature_detection: str
    coverage: str
    single_beam_can_claim: bool

    def tvu_max(self, depth_m: FloatArray) -> FloatArray:
        out: FloatArray = np.sqrt(self.a_m ** 2 + (self.b * np.asarray(depth_m, float)) ** 2)
        return out

    def thu_max(self, depth_m: FloatArray) -> FloatArray:
        out: FloatArray = self.thu_c_m + self.thu_k * np.asarray(depth_m, float)
        return out


#: Highest first (S-44 6th ed., Table 1).
ORDERS: tuple[Order, ...] = (
    Order("Exclusive", 0.15, 0.0075, 1.0, 0.0, "cubic features > 0.5 m", "200 %", False),
    Order("Special", 0.25, 0.0075, 2.0, 0.0, "cubic features > 1 m", "100 %", False),
    Order("1a", 0.5, 0.013, 5.0, 0.05, "cubic features > 2 m (depths < 40 m)", "100 %", False),
    Order("1b", 0.5, 0.013, 5.0, 0.05, "not applicable", "5 %", True),
    Order("2", 1.0, 0.023, 20.0, 0.10, "not applicable", "5 %", True),
)
ORDER_NAMES = tuple(o.name for o in ORDERS)
NONE = "none"

SINGLE_BEAM_STATEMENT = (
    "Single-beam soundings measure the bed only under the boat's track. This survey "
    "cannot claim feature detection or full bathymetric coverage, so it cannot be "
    "certified as IHO S-44 Exclusive, Special or Order 1a whatever its uncertainties; "
    "as a survey it can at most be Order 1b (5 % coverage, no feature detection) when "
    "its uncertainties meet 1b. The orders below say which uncertainty limits the "
    "soundings and nodes meet, nothing more."
)


def classify(depth_m: FloatArray, tvu95_m: FloatArray, thu95_m: FloatArray) -> npt.NDArray[np.int64]:
    """Index into :data:`ORDERS` of the highest order met per element; ``len(ORDERS)``
    where none is met (or the inputs are NaN)."""
    d = np.abs(np.asarray(depth_m, float))
    v = np.asarray(tvu95_m, float)
    h = np.asarray(thu95_m, float)
    out = np.full(d.shape, len(ORDERS), np.int64)
    for i in range(len(ORDERS) - 1, -1, -1):
        o = ORDERS[i]
        meets = (v <= o.tvu_max(d)) & (h <= o.thu_max(d))
        out[meets] = i
    return out


def order_name(i: int) -> str:
    return ORDERS[i].name if 0 <= i < len(ORDERS) else NONE


def survey_summary(depth_m: FloatArray, tvu95_m: FloatArray, thu95_m: FloatArray) -> dict[str, object]:
    """Per order the share of nodes meeting it; the highest order met by every node and
    by 95 % of them; the order a single-beam survey may claim."""
    ok = np.isfinite(depth_m) & np.isfinite(tvu95_m) & np.isfinite(thu95_m)
    cls = classify(depth_m[ok], tvu95_m[ok], thu95_m[ok])
    n = int(ok.sum())
    share = {o.name: (float(np.mean(cls <= i)) * 100.0 if n else 0.0) for i, o in enumerate(ORDERS)}
    all_idx = int(cls.max()) if n else len(ORDERS)
    p95 = next((o.name for o in ORDERS if share[o.name] >= 95.0), NONE)
    claim = NONE
    for o in ORDERS:
        if o.single_beam_can_claim and share[o.name] >= 100.0 - 1e-9:
            claim = o.name
            break
    return {
        "nodes": n,
        "pct_meeting": share,
        "order_met_by_all_nodes": order_name(all_idx),
        "order_met_by_95pct_of_nodes": p95,
        "single_beam_survey_order": claim,
        "statement": SINGLE_BEAM_STATEMENT,
        "table": [
            {"order": o.name, "tvu_a_m": o.a_m, "tvu_b": o.b, "thu_m": o.thu_c_m, "thu_pct_depth": o.thu_k * 100,
             "feature_detection": o.feature_detection, "coverage": o.coverage}
            for o in ORDERS
        ],
    }
