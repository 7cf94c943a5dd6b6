"""The plan file's single fields checked: format versions, numbers, parameters, metrics.

The reader (:mod:`missions.plans.planfile`) checks the file's structure with these;
each check fails with :class:`~missions.errors.PlanFileError` naming the file, the
field and the value. Standard library only.
"""

from __future__ import annotations

import math
from typing import Any, NoReturn, TypeGuard

from missions.errors import PlanFileError

#: The QGroundControl plan-file format versions this reader knows (absent: accepted).
_QGC_VERSIONS = (("version", 1), ("mission.version", 2), ("geoFence.version", 2))


def check_versions(doc: dict[str, Any], src: str) -> None:
    """Refuse a file of a format version we do not know, rather than misread it."""
    for dotted, known in _QGC_VERSIONS:
        obj: Any = doc
        *parents, key = dotted.split(".")
        for name in parents:
            obj = obj.get(name) if isinstance(obj, dict) else None
        if isinstance(obj, dict) and key in obj and (obj[key] != known or isinstance(obj[key], bool)):
            raise PlanFileError(src, dotted, f"format version {obj[key]!r} is not known to this "
                                f"Riverine (expected {known})")


#: The plan's numeric parameters: lower bound and unit (docs/contracts.md). A footprint
#: of -5 m or NaN would otherwise give "covered 0.0 %", or a traceback from the geometry.
PARAMETER_UNITS: dict[str, str] = {
    "spacing_m": "metres", "footprint_m": "metres", "margin_m": "metres", "delta_w_m": "metres",
    "min_cluster_m": "metres", "simplify_m": "metres", "turn_radius_m": "metres",
    "z_alpha_deg": "degrees", "z_theta0_deg": "degrees", "z_fixed_deg": "degrees", "z_delta_eps": "fraction",
    "boat_speed_mps": "m/s", "wp_speed_mps": "m/s",
}
NON_NEGATIVE = frozenset({"margin_m", "simplify_m", "z_delta_eps"})
#: Upper bounds: a river reach is not wider than 100 km; angles are under 90 degrees.
PARAMETER_MAX = {"metres": 100_000.0, "degrees": 90.0, "fraction": 1_000.0, "m/s": 50.0}


def is_number(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def is_int(x: object) -> TypeGuard[int]:
    return isinstance(x, int) and not isinstance(x, bool)


def short(x: object) -> str:
    s = repr(x)
    return s if len(s) <= 60 else s[:57] + "..."


class FieldChecks:
    """The checks of single fields, each failing with the file, the field and the value."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, message: str) -> NoReturn:
        raise PlanFileError(self.source, field, message)

    def obj(self, x: object, field: str) -> dict[str, Any]:
        if not isinstance(x, dict):
            self.fail(field, f"expected a JSON object, got {short(x)}")
        return x

    def equal(self, obj: dict[str, Any], key: str, want: object, prefix: str = "") -> None:
        got = obj.get(key)
        if got != want or isinstance(got, bool):
            self.fail(prefix + key, f"expected {want!r}, got {short(got)}")

    def latlon(self, field: str, lat: float, lon: float) -> None:
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (lat == 0.0 and lon == 0.0):
            self.fail(field, f"expected a WGS84 (lat, lon), got ({lat!r}, {lon!r})")

    def metrics(self, raw: object) -> dict[str, Any]:
        m = dict(self.obj(raw, "riverine.metrics"))
        warnings = m.get("warnings", [])
        if not isinstance(warnings, list) or not all(isinstance(w, str) for w in warnings):
            self.fail("riverine.metrics.warnings", f"expected a list of sentences, got {short(warnings)}")
        return m

    def parameters(self, params: dict[str, Any]) -> None:
        """The numbers the metrics and the survey take from the file, checked like the command line's."""
        for key, unit in PARAMETER_UNITS.items():
            if params.get(key) is None:
                continue
            v = params[key]
            positive = key not in NON_NEGATIVE
            if not (is_number(v) and (v > 0 if positive else v >= 0) and v <= PARAMETER_MAX[unit]):
                self.fail(f"riverine.parameters.{key}",
                          f"expected a finite number of {unit}, {'more than 0' if positive else 'zero or more'} "
                          f"and at most {PARAMETER_MAX[unit]:g}, got {short(v)}")
        current = params.get("current")
        if current is not None and not isinstance(current, str):
            self.fail("riverine.parameters.current",
                      f"expected a current as `riverine plan --current` takes it, got {short(current)}")
        end = params.get("end_lonlat")
        if end is not None:
            if not isinstance(end, list) or len(end) != 2 or not all(is_number(c) for c in end):
                self.fail("riverine.parameters.end_lonlat", f"expected [lon, lat], got {short(end)}")
            self.latlon("riverine.parameters.end_lonlat", float(end[1]), float(end[0]))
