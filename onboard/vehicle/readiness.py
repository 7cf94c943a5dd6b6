"""Is the autopilot ready to start a mission? Its own word, not a GPS fix.

Seen on ArduPilot Rover SITL (4.7, boat): a 3D fix arrives seconds after boot, the
pre-arm bit in SYS_STATUS turns healthy ~23 s after boot, but the EKF only uses
GPS ~40 s after boot (EKF_STATUS_REPORT flags 0xa7 -> 0x33f, STATUSTEXT "EKF3 IMU0
is using GPS"); until then arming may be accepted and AUTO refused ("Flight mode
change failed"). So ready means: heartbeats, an EKF absolute position (not
constant-position mode), and the pre-arm checks passing. Pure: samples in, a
verdict out.
"""

from __future__ import annotations

from dataclasses import dataclass

from onboard.vehicle import telemetry as tm

READY = "ready to start"
#: A "PreArm: ..." text older than this no longer explains the state.
PREARM_TEXT_MAX_AGE_S = 60.0


@dataclass(frozen=True, slots=True)
class Readiness:
    ready: bool
    reason: str
    """"ready to start", or the autopilot's own reason it is not (its "PreArm: ..." text
    when it said one)."""

    def to_dict(self) -> dict[str, object]:
        return {"ready": self.ready, "reason": self.reason}


def assess(
    *,
    connected: bool,
    ekf: tm.EkfStatus | None,
    health: tm.Health | None,
    prearm_text: tm.StatusText | None,
    now_mono_ns: int,
) -> Readiness:
    if not connected:
        return Readiness(False, "no heartbeat from the autopilot")
    said = None
    if prearm_text is not None and now_mono_ns - prearm_text.t_mono_ns <= PREARM_TEXT_MAX_AGE_S * 1e9:
        said = prearm_text.text
    if ekf is None:
        return Readiness(False, said or "the autopilot has not reported its EKF status yet")
    if not ekf.position_ok:
        return Readiness(
            False, said or f"autopilot EKF has no position estimate yet (EKF flags 0x{ekf.flags:x})"
        )
    if health is not None and health.prearm_ok is False:
        return Readiness(False, said or "autopilot pre-arm checks failing")
    return Readiness(True, READY)
