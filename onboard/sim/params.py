"""The parameter set of the simulated Rover (a plausible subset of ArduPilot's)."""

from __future__ import annotations

from dataclasses import dataclass

# MAV_PARAM_TYPE values as ArduPilot reports them.
INT8 = 2
INT16 = 4
INT32 = 6
REAL32 = 9


@dataclass
class Param:
    name: str
    value: float
    ptype: int


# Defaults are ArduPilot Rover's unless a comment says why not.
_DEFAULTS: tuple[tuple[str, float, int], ...] = (
    ("FRAME_CLASS", 2, INT8),  # 2 = boat
    ("FRAME_TYPE", 0, INT8),
    ("SYSID_THISMAV", 1, INT16),
    ("SYSID_MYGCS", 255, INT16),
    ("INITIAL_MODE", 0, INT8),  # MANUAL: Rover boots in MANUAL
    ("MODE_CH", 8, INT8),
    ("WP_SPEED", 2.0, REAL32),
    ("WP_RADIUS", 2.0, REAL32),
    ("WP_OVERSHOOT", 2.0, REAL32),
    ("WP_PIVOT_ANGLE", 0, INT16),
    ("CRUISE_SPEED", 2.0, REAL32),
    ("CRUISE_THROTTLE", 50, INT8),
    ("RTL_SPEED", 0.0, REAL32),
    ("LOIT_TYPE", 0, INT8),
    ("LOIT_RADIUS", 2.0, REAL32),
    ("MIS_DONE_BEHAVE", 0, INT8),  # 0 hold in AUTO, 1 LOITER, 2 ACRO, 3 MANUAL
    ("MIS_RESTART", 0, INT8),
    ("MIS_TOTAL", 1, INT16),
    ("ATC_ACCEL_MAX", 1.0, REAL32),
    ("ATC_DECEL_MAX", 2.0, REAL32),
    ("ATC_TURN_MAX_G", 0.6, REAL32),
    ("ATC_STR_RAT_MAX", 45.0, REAL32),
    ("FS_ACTION", 1, INT8),  # 1 RTL
    ("FS_TIMEOUT", 1.5, REAL32),
    ("FS_THR_ENABLE", 0, INT8),  # no RC receiver on the simulated boat
    ("FS_GCS_ENABLE", 0, INT8),
    ("FS_EKF_ACTION", 1, INT8),  # 1 Hold
    ("FS_EKF_THRESH", 0.8, REAL32),
    ("FS_CRASH_CHECK", 0, INT8),
    ("BATT_MONITOR", 4, INT8),
    ("BATT_CAPACITY", 10000, INT32),
    ("BATT_LOW_VOLT", 10.5, REAL32),
    ("BATT_ARM_VOLT", 0.0, REAL32),  # minimum voltage to arm (0: no check), as ArduPilot
    ("BATT_CRT_VOLT", 10.0, REAL32),
    ("BATT_FS_LOW_ACT", 1, INT8),  # RTL; ArduPilot ships 0 (nothing): a survey boat sets it
    ("BATT_FS_CRT_ACT", 2, INT8),  # Hold
    ("ARMING_CHECK", 1, INT32),
    ("ARMING_REQUIRE", 1, INT8),
    ("GPS_TYPE", 2, INT8),
    ("EK3_ENABLE", 1, INT8),
    ("SR0_POSITION", 1, INT8),
    ("SR0_EXT_STAT", 1, INT8),
    ("SR0_EXTRA1", 1, INT8),
    ("SR0_EXTRA2", 1, INT8),
    ("SR0_EXTRA3", 1, INT8),
    ("STAT_RUNTIME", 0, INT32),
)


class ParamTable:
    """Ordered parameters with ArduPilot's float-on-the-wire semantics."""

    def __init__(self) -> None:
        self._items: list[Param] = [Param(n, float(v), t) for n, v, t in _DEFAULTS]
        self._index = {p.name: i for i, p in enumerate(self._items)}

    def __len__(self) -> int:
        return len(self._items)

    def get(self, name: str) -> float:
        return self._items[self._index[name]].value

    def by_name(self, name: str) -> tuple[int, Param] | None:
        i = self._index.get(name)
        return None if i is None else (i, self._items[i])

    def by_index(self, i: int) -> Param | None:
        return self._items[i] if 0 <= i < len(self._items) else None

    def set(self, name: str, value: float) -> Param | None:
        i = self._index.get(name)
        if i is None:
            return None
        p = self._items[i]
        # Integer parameters store whole numbers, as ArduPilot's AP_Int* do.
        p.value = float(round(value)) if p.ptype != REAL32 else float(value)
        return p

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self._items)
