"""The executor's state machine, row by row of its table (onboard/executor/machine.py).

Pure functions: no vehicle, no clock, no I/O.
"""

from __future__ import annotations

import pytest

from onboard.common.event_kinds import EventKind
from onboard.executor.machine import (
    MISSION_STATE_COMPLETE,
    ExecState,
    VehicleView,
    on_heartbeat,
    on_mission_current,
    reconcile,
)
from onboard.vehicle.modes import RoverMode

S = ExecState
AUTO, LOITER, HOLD, MANUAL = (int(RoverMode.AUTO), int(RoverMode.LOITER), int(RoverMode.HOLD),
                              int(RoverMode.MANUAL))


def view(armed: bool = True, mode: int | None = AUTO, mission_state: int | None = 3,
         seq: int | None = 4, rebooted: bool = False) -> VehicleView:
    return VehicleView(armed, mode, mission_state, seq, rebooted)


# -- reconcile: a snapshot after a restart or a link loss -------------------------------

@pytest.mark.parametrize("was", [S.RUNNING, S.PAUSED, S.STARTING, S.OVERRIDDEN, S.INTERRUPTED])
@pytest.mark.parametrize("armed", [True, False])
def test_a_finished_mission_is_complete_whatever_happened_before(was: ExecState, armed: bool) -> None:
    d = reconcile(was, view(armed=armed, mission_state=MISSION_STATE_COMPLETE))
    assert (d.state, d.event) == (S.COMPLETE, EventKind.COMPLETED)


@pytest.mark.parametrize("was", [S.OVERRIDDEN, S.INTERRUPTED])
def test_overridden_and_interrupted_wait_for_the_operator(was: ExecState) -> None:
    d = reconcile(was, view(armed=True, mode=AUTO))
    assert (d.state, d.event) == (was, None), "never resumes on its own"


@pytest.mark.parametrize("was", [S.RUNNING, S.PAUSED, S.STARTING])
def test_a_disarmed_or_rebooted_vehicle_interrupts(was: ExecState) -> None:
    d = reconcile(was, view(armed=False, mode=MANUAL, seq=0))
    assert (d.state, d.event, d.why) == (S.INTERRUPTED, EventKind.INTERRUPTED, "vehicle disarmed")
    d = reconcile(was, view(armed=True, rebooted=True))
    assert (d.state, d.event, d.why) == (S.INTERRUPTED, EventKind.INTERRUPTED, "autopilot rebooted")


def test_running_in_auto_carries_on_at_the_vehicles_item() -> None:
    d = reconcile(S.RUNNING, view(mode=AUTO, seq=7))
    assert (d.state, d.event, d.current_index, d.expected_mode) == (S.RUNNING, None, 6, AUTO)
    # Killed half-way through start: the vehicle got going.
    assert reconcile(S.STARTING, view(mode=AUTO, seq=1)).state == S.RUNNING


@pytest.mark.parametrize("mode", [LOITER, HOLD])
def test_paused_in_a_holding_mode_stays_paused(mode: int) -> None:
    d = reconcile(S.PAUSED, view(mode=mode))
    assert (d.state, d.event, d.expected_mode) == (S.PAUSED, None, mode)


@pytest.mark.parametrize(("was", "mode"), [(S.RUNNING, MANUAL), (S.RUNNING, LOITER),
                                           (S.PAUSED, AUTO), (S.PAUSED, MANUAL)])
def test_any_other_mode_is_the_operators(was: ExecState, mode: int) -> None:
    d = reconcile(was, view(mode=mode))
    assert (d.state, d.event) == (S.OVERRIDDEN, EventKind.OVERRIDE)
    assert was.value in d.why


# -- following the heartbeat ------------------------------------------------------------

@pytest.mark.parametrize("state", [S.IDLE, S.LOADED, S.READY, S.STARTING, S.OVERRIDDEN,
                                   S.INTERRUPTED, S.ABORTED, S.COMPLETE])
def test_heartbeats_change_nothing_outside_running_and_paused(state: ExecState) -> None:
    assert on_heartbeat(state, view(armed=False, mode=MANUAL, rebooted=True), was_armed=True,
                        expected_mode=AUTO, settling=False) is None


@pytest.mark.parametrize(("v", "was_armed", "why"), [
    (view(armed=False, mode=HOLD), True, "vehicle disarmed"),
    (view(armed=False, mode=HOLD), False, "vehicle not armed"),
    (view(armed=False, mode=int(RoverMode.INITIALISING)), True, "autopilot rebooted"),
    (view(armed=True, rebooted=True), True, "autopilot rebooted"),
])
def test_heartbeat_interruptions(v: VehicleView, was_armed: bool, why: str) -> None:
    for state in (S.RUNNING, S.PAUSED):
        d = on_heartbeat(state, v, was_armed=was_armed, expected_mode=AUTO, settling=False)
        assert d is not None and (d.state, d.event, d.why) == (S.INTERRUPTED, EventKind.INTERRUPTED, why)


def test_a_mode_the_daemon_did_not_set_is_an_override_after_the_settle_time() -> None:
    v = view(mode=MANUAL)
    assert on_heartbeat(S.RUNNING, v, was_armed=True, expected_mode=AUTO, settling=True) is None
    d = on_heartbeat(S.RUNNING, v, was_armed=True, expected_mode=AUTO, settling=False)
    assert d is not None and (d.state, d.event) == (S.OVERRIDDEN, EventKind.OVERRIDE)
    assert on_heartbeat(S.RUNNING, view(mode=AUTO), was_armed=True, expected_mode=AUTO,
                        settling=False) is None


# -- following MISSION_CURRENT ----------------------------------------------------------

def test_mission_current_tracks_items_completion_and_resets() -> None:
    kw = {"n_items": 10, "current_index": 3}
    assert on_mission_current(S.PAUSED, mission_state=MISSION_STATE_COMPLETE, seq=10, **kw) is None
    d = on_mission_current(S.RUNNING, mission_state=MISSION_STATE_COMPLETE, seq=10, **kw)
    assert d is not None and (d.state, d.event) == (S.COMPLETE, EventKind.COMPLETED)
    d = on_mission_current(S.RUNNING, mission_state=3, seq=6, **kw)
    assert d is not None and (d.state, d.event, d.current_index) == (S.RUNNING, EventKind.CURRENT_ITEM, 5)
    assert on_mission_current(S.RUNNING, mission_state=3, seq=4, **kw) is None, "same item"
    assert on_mission_current(S.RUNNING, mission_state=3, seq=11, **kw) is None, "not in the plan"
    d = on_mission_current(S.RUNNING, mission_state=2, seq=1, **kw)
    assert d is not None and (d.state, d.event) == (S.INTERRUPTED, EventKind.INTERRUPTED)
    # The first item after a start is not a reset.
    d = on_mission_current(S.RUNNING, mission_state=3, seq=1, n_items=10, current_index=None)
    assert d is not None and d.state == S.RUNNING


# -- a plan flown leg after leg -----------------------------------------------------------

def test_the_end_of_a_leg_that_is_not_the_last_is_the_next_leg_not_completion() -> None:
    leg2 = {"n_items": 30, "current_index": 14, "first_index": 10}
    d = on_mission_current(S.RUNNING, mission_state=MISSION_STATE_COMPLETE, seq=10, last_leg=False, **leg2)
    assert d is not None and (d.state, d.event) == (S.RUNNING, EventKind.LEG)
    d = on_mission_current(S.RUNNING, mission_state=MISSION_STATE_COMPLETE, seq=10, last_leg=True, **leg2)
    assert d is not None and (d.state, d.event) == (S.COMPLETE, EventKind.COMPLETED)
    # The vehicle's seq counts from the leg's first item.
    d = on_mission_current(S.RUNNING, mission_state=3, seq=6, **leg2)
    assert d is not None and d.current_index == 15
    for was in (S.RUNNING, S.PAUSED, S.STARTING):
        d = reconcile(was, VehicleView(True, LOITER, MISSION_STATE_COMPLETE, 10, first_index=10, last_leg=False))
        assert (d.state, d.event) == (S.RUNNING, EventKind.LEG), was
    d = reconcile(S.RUNNING, VehicleView(True, AUTO, 3, 7, first_index=10, last_leg=False))
    assert (d.state, d.current_index) == (S.RUNNING, 16)
    d = reconcile(S.INTERRUPTED, VehicleView(False, MANUAL, MISSION_STATE_COMPLETE, 10, last_leg=False))
    assert (d.state, d.event) == (S.INTERRUPTED, None), "waits for the operator"
