"""The executor's state machine: states, and pure transition functions.

No I/O and no clock: each function takes the executor's state and what the
vehicle shows (a :class:`VehicleView`, or one telemetry value) and returns a
:class:`Decision` — the next state, the event to announce (if any) and why — or
``None`` when nothing changes. :class:`~onboard.executor.executor.MissionExecutor`
applies decisions; the table below is what these functions implement (and what
tests/test_executor_machine.py checks, row by row).

============================  ============================================  =====================  ============
state                         observation                                   next state             event
============================  ============================================  =====================  ============
running, paused, starting*    mission_state complete, the last leg          complete               complete
running, paused               mission_state complete, not the last leg      running (next leg)     leg
overridden, interrupted       (anything but complete)                       unchanged              —
running, paused               autopilot rebooted                            interrupted            interrupted
running, paused               disarmed                                      interrupted            interrupted
running                       armed, AUTO                                   running                —
paused                        armed, LOITER or HOLD                         paused                 —
running, paused               armed, another mode (after the settle time)   overridden             override
running                       MISSION_CURRENT complete, the last leg        complete               complete
running                       MISSION_CURRENT complete, not the last leg    running (next leg)     leg
running                       MISSION_CURRENT back to seq <= 1 from later   interrupted            interrupted
============================  ============================================  =====================  ============

``*`` a daemon killed half-way through ``start`` re-attaches as if ``running``: the
vehicle then tells whether it got going. The first four rows and "running, AUTO"
/ "paused, LOITER" are :func:`reconcile` (after a restart or a link loss, from a
snapshot); the heartbeat rows are :func:`on_heartbeat`, the MISSION_CURRENT rows
:func:`on_mission_current` (while following the vehicle).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from onboard.common.event_kinds import EventKind
from onboard.vehicle.modes import RoverMode, mode_name

MISSION_STATE_COMPLETE = 5


class ExecState(StrEnum):
    IDLE = "idle"
    LOADED = "loaded"
    """Validated, not (or no longer) on the vehicle."""
    READY = "ready"
    """Uploaded and verified; ``start`` may be called."""
    STARTING = "starting"
    RUNNING = "running"
    PAUSED = "paused"
    OVERRIDDEN = "overridden"
    INTERRUPTED = "interrupted"
    ABORTED = "aborted"
    COMPLETE = "complete"


#: States of a run in progress: the run's log is open, and ``abort`` applies.
ACTIVE = (ExecState.RUNNING, ExecState.PAUSED, ExecState.OVERRIDDEN, ExecState.INTERRUPTED)
#: States the executor follows the vehicle in (the others wait for a command).
FOLLOWING = (ExecState.RUNNING, ExecState.PAUSED)
PAUSE_MODES = (int(RoverMode.LOITER), int(RoverMode.HOLD))


@dataclass(frozen=True, slots=True)
class VehicleView:
    """What the executor knows of the vehicle at one moment."""

    armed: bool
    mode: int | None
    mission_state: int | None = None
    mission_seq: int | None = None
    rebooted: bool = False
    """The autopilot rebooted since the executor last commanded it."""
    first_index: int = 0
    """The plan item at seq 1 of the mission on the vehicle (the first item of its leg)."""
    last_leg: bool = True
    """The mission on the vehicle is the plan's last leg (a plan that fits has one leg)."""


@dataclass(frozen=True, slots=True)
class Decision:
    state: ExecState
    event: EventKind | None = None
    why: str = ""
    expected_mode: int | None = None
    """The mode the daemon now owns (a different one is an override); None: none."""
    current_index: int | None = None
    """The plan item the vehicle is heading to, when the observation tells."""


def reconcile(was: ExecState, v: VehicleView) -> Decision:
    """Our state from a snapshot of the vehicle (after a restart or a link loss)."""
    if was == ExecState.STARTING:
        was = ExecState.RUNNING
    if v.mission_state == MISSION_STATE_COMPLETE and was in FOLLOWING and not v.last_leg:
        return Decision(ExecState.RUNNING, EventKind.LEG, "leg complete")
    if v.mission_state == MISSION_STATE_COMPLETE and v.last_leg:
        return Decision(ExecState.COMPLETE, EventKind.COMPLETED, "mission complete")
    if was in (ExecState.OVERRIDDEN, ExecState.INTERRUPTED):
        return Decision(was)
    if v.rebooted:
        return Decision(ExecState.INTERRUPTED, EventKind.INTERRUPTED, "autopilot rebooted")
    if not v.armed:
        return Decision(ExecState.INTERRUPTED, EventKind.INTERRUPTED, "vehicle disarmed")
    if was == ExecState.RUNNING and v.mode == RoverMode.AUTO:
        idx = v.mission_seq - 1 + v.first_index if v.mission_seq is not None and v.mission_seq >= 1 else None
        return Decision(ExecState.RUNNING, expected_mode=int(RoverMode.AUTO), current_index=idx)
    if was == ExecState.PAUSED and v.mode in PAUSE_MODES:
        return Decision(ExecState.PAUSED, expected_mode=v.mode)
    return Decision(ExecState.OVERRIDDEN, EventKind.OVERRIDE,
                    f"vehicle in {mode_name(v.mode)} while the record says {was.value}")


def on_heartbeat(state: ExecState, v: VehicleView, *, was_armed: bool | None,
                 expected_mode: int | None, settling: bool) -> Decision | None:
    """A heartbeat while following the vehicle: interruption or override, else None."""
    if state not in FOLLOWING:
        return None
    if v.rebooted:
        return Decision(ExecState.INTERRUPTED, EventKind.INTERRUPTED, "autopilot rebooted")
    if not v.armed:
        if v.mode == RoverMode.INITIALISING:
            why = "autopilot rebooted"  # seen before time_boot_ms tells the link
        else:
            why = "vehicle disarmed" if was_armed else "vehicle not armed"
        return Decision(ExecState.INTERRUPTED, EventKind.INTERRUPTED, why)
    if expected_mode is not None and v.mode != expected_mode and not settling:
        return Decision(ExecState.OVERRIDDEN, EventKind.OVERRIDE,
                        f"mode changed to {mode_name(v.mode)}, the daemon set "
                        f"{mode_name(expected_mode)}")
    return None


def on_mission_current(state: ExecState, *, mission_state: int | None, seq: int, n_items: int,
                       current_index: int | None, first_index: int = 0,
                       last_leg: bool = True) -> Decision | None:
    """A MISSION_CURRENT while running: completion (of a leg or of the plan), a new item,
    or a reset under us. ``seq`` is the vehicle's, ``first_index`` the plan item at seq 1."""
    if state != ExecState.RUNNING:
        return None
    if mission_state == MISSION_STATE_COMPLETE:
        if not last_leg:
            return Decision(ExecState.RUNNING, EventKind.LEG, "leg complete")
        return Decision(ExecState.COMPLETE, EventKind.COMPLETED, "mission complete")
    idx = seq - 1 + first_index
    if not 0 <= idx < n_items or idx == current_index:
        return None
    if current_index is not None and idx < current_index and seq <= 1:
        return Decision(ExecState.INTERRUPTED, EventKind.INTERRUPTED,
                        "autopilot reset its mission to the start")
    return Decision(ExecState.RUNNING, EventKind.CURRENT_ITEM, "", current_index=idx)
