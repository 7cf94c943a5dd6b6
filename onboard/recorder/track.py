"""The boat's track for Foxglove's Map (``/track``): thinned points, re-sent now and then."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field


@dataclass(slots=True)
class Track:
    points: list[tuple[float, float]] = field(default_factory=list)
    last_emit_ns: int | None = None
    dirty: bool = False

    def add(self, lat: float, lon: float, min_step_m: float, max_points: int) -> None:
        pts = self.points
        if pts:
            plat, plon = pts[-1]
            dy = (lat - plat) * 111_320.0
            dx = (lon - plon) * 111_320.0 * math.cos(math.radians(lat))
            if dx * dx + dy * dy < min_step_m**2:
                return
        pts.append((lat, lon))
        self.dirty = True
        if len(pts) > max_points:
            # Halve the resolution, keep the newest point: the Map panel needs the shape.
            self.points = pts[:-1:2] + [pts[-1]]

    def due(self, now: int, interval_s: float, run_id: str | None) -> str | None:
        """The track as GeoJSON text when it changed and ``interval_s`` has passed."""
        if not self.dirty or len(self.points) < 2:
            return None
        if self.last_emit_ns is not None and now - self.last_emit_ns < int(interval_s * 1e9):
            return None
        self.last_emit_ns = now
        self.dirty = False
        geo = {
            "type": "Feature",
            "properties": {"name": "track", "run": run_id},
            "geometry": {"type": "LineString", "coordinates": [[lon, lat] for lat, lon in self.points]},
        }
        return json.dumps(geo, separators=(",", ":"))
