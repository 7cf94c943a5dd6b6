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
:func:`on_mission_current` (while following the vehicle), and MISSION_ITEM_REACHED of
the plan's last item (complete) or of a leg's last item (the next leg) is
:func:`on_item_reached`.

Commands go through :func:`on_command` (the table is :data:`COMMAND_TABLE`, printed
in docs/executor.md by :func:`command_table_markdown`): a :class:`Refusal` (nothing
changes), or a :class:`Decision` whose ``state`` holds while the command runs,
``done()`` once it succeeded and ``failed()`` if it did not. What a re-attach finds is
:func:`attached`; a leg that cannot be started is :func:`leg_failed`. The executor
changes its state only by carrying out these decisions.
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
    then: ExecState | None = None
    """A command's: the state once it succeeded (None: ``state``)."""
    otherwise: ExecState | None = None
    """A command's: the state if it failed (None: ``state``, unchanged)."""

    def done(self) -> Decision:
        """The command succeeded."""
        return Decision(self.then or self.state, self.event, self.why)

    def failed(self) -> Decision:
        """The command failed (what it did not do is as if never asked)."""
        return Decision(self.otherwise or self.state, None, self.why)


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


def on_item_reached(state: ExecState, *, index: int, n_items: int, leg_last_item: int,
                    last_leg: bool, current_leg: bool) -> Decision | None:
    """A MISSION_ITEM_REACHED of plan item ``index`` while running: the plan's last item
    completes the run; the last item of a leg that is not the plan's last (and is the
    one on the vehicle, ``current_leg``) puts up the next leg."""
    if state != ExecState.RUNNING:
        return None
    if index == n_items - 1:
        return Decision(ExecState.COMPLETE, EventKind.COMPLETED, "mission complete")
    if index == leg_last_item and not last_leg and current_leg:
        return Decision(ExecState.RUNNING, EventKind.LEG, "leg complete")
    return None


def leg_failed(why: str) -> Decision:
    """The next leg could not be uploaded or started: the run is interrupted there."""
    return Decision(ExecState.INTERRUPTED, EventKind.INTERRUPTED, why)


def attached(was: ExecState, *, on_vehicle: bool, v: VehicleView) -> Decision:
    """Our state after a re-attach to a record left in state ``was``: a plan loaded or
    ready is ready again if the vehicle still holds it (else loaded); a run in progress
    is reconciled with the vehicle, or interrupted if the mission is gone from it."""
    if was in (ExecState.LOADED, ExecState.READY):
        return Decision(ExecState.READY if on_vehicle else ExecState.LOADED)
    if not on_vehicle:
        return Decision(ExecState.INTERRUPTED, EventKind.INTERRUPTED,
                        "the mission is no longer on the vehicle")
    return reconcile(was, v)


# -- commands ------------------------------------------------------------------------

class Command(StrEnum):
    LOAD = "load"
    UPLOAD = "upload"
    START = "start"
    PAUSE = "pause"
    RESUME = "resume"
    ABORT = "abort"
    ATTACH = "attach"


@dataclass(frozen=True, slots=True)
class CommandFacts:
    """What a command's decision needs besides the state."""

    plan_loaded: bool = True
    armed: bool = False
    """The vehicle is armed (a paused run then resumes at the same item)."""


@dataclass(frozen=True, slots=True)
class Refusal:
    """A command the table refuses in a state: nothing changes, nothing is sent."""

    command: Command
    state: ExecState
    why: str

    @property
    def message(self) -> str:
        return f"{self.command.value} refused: {self.why} (state {self.state.value})"


@dataclass(frozen=True, slots=True)
class CommandRow:
    """One row of the command table: in ``states``, ``command`` does this."""

    command: Command
    states: tuple[ExecState, ...]
    during: ExecState | None
    """The state while it runs (None: unchanged)."""
    then: ExecState | None
    """The state once it succeeded (None: decided by what it finds)."""
    otherwise: ExecState | None
    """The state if it fails (None: unchanged)."""
    event: EventKind | None
    note: str = ""


IN_PROGRESS = (ExecState.STARTING, *ACTIVE)
AT_REST = (ExecState.IDLE, ExecState.LOADED, ExecState.READY, ExecState.ABORTED, ExecState.COMPLETE)
_IN_PROGRESS_WHY = "a mission is in progress; abort it first"

#: Every command and where it applies; anywhere else it is refused (:data:`REFUSALS`).
COMMAND_TABLE: tuple[CommandRow, ...] = (
    CommandRow(Command.LOAD, AT_REST, None, ExecState.LOADED, None, EventKind.LOADED,
               "validated first: a rejected plan changes nothing; then uploaded (the upload row)"),
    CommandRow(Command.UPLOAD, AT_REST, None, ExecState.READY, ExecState.LOADED, EventKind.UPLOADED,
               "a plan must be loaded"),
    CommandRow(Command.START, (ExecState.READY,), ExecState.STARTING, ExecState.RUNNING,
               ExecState.READY, EventKind.STARTED, "after the pre-start checks (a failure changes nothing)"),
    CommandRow(Command.PAUSE, (ExecState.RUNNING,), None, ExecState.PAUSED, None, EventKind.PAUSED),
    CommandRow(Command.RESUME, (ExecState.PAUSED,), None, ExecState.RUNNING, None, EventKind.RESUMED,
               "armed: AUTO at the same item"),
    CommandRow(Command.RESUME, (ExecState.PAUSED, ExecState.OVERRIDDEN, ExecState.INTERRUPTED), None,
               ExecState.RUNNING, None, EventKind.RESEATED,
               "re-seated at the resume point (paused: when disarmed)"),
    CommandRow(Command.ABORT, IN_PROGRESS, None, ExecState.ABORTED, None, EventKind.ABORTED),
    CommandRow(Command.ATTACH, (ExecState.IDLE,), None, None, None, EventKind.REATTACHED,
               "the state from the record and the vehicle (attached)"),
)


def _refusal_why(state: ExecState, command: Command, facts: CommandFacts) -> str | None:
    """Why ``command`` is refused in ``state`` (None: it applies)."""
    if command == Command.LOAD:
        return _IN_PROGRESS_WHY if state in IN_PROGRESS else None
    if command == Command.UPLOAD:
        if not facts.plan_loaded:
            return "no plan loaded"
        return _IN_PROGRESS_WHY if state in IN_PROGRESS else None
    if command == Command.START:
        return None if state == ExecState.READY else {
            ExecState.IDLE: "no plan loaded",
            ExecState.LOADED: "the plan is not uploaded",
            ExecState.ABORTED: "the run was aborted; load the plan again to fly it again",
            ExecState.COMPLETE: "the run is complete; load the plan again to fly it again",
        }.get(state, "a mission is already in progress")
    if command == Command.PAUSE:
        return None if state == ExecState.RUNNING else "the mission is not running"
    if command == Command.RESUME:
        ok = (ExecState.PAUSED, ExecState.OVERRIDDEN, ExecState.INTERRUPTED)
        return None if state in ok else "nothing to resume"
    if command == Command.ABORT:
        return None if state in IN_PROGRESS else "no mission in progress"
    return None if state == ExecState.IDLE else "a plan is already loaded; attach picks up a run after a restart"


def on_command(state: ExecState, command: Command, facts: CommandFacts = CommandFacts()
               ) -> Decision | Refusal:
    """What ``command`` does in ``state`` (the rows of :data:`COMMAND_TABLE`)."""
    why = _refusal_why(state, command, facts)
    if why is not None:
        return Refusal(command, state, why)
    if command == Command.RESUME:
        same_item = state == ExecState.PAUSED and facts.armed
        ev, how = ((EventKind.RESUMED, "at the same item") if same_item
                   else (EventKind.RESEATED, "from the resume point"))
        return Decision(state, ev, how, then=ExecState.RUNNING)
    row = next(r for r in COMMAND_TABLE if r.command == command and state in r.states)
    return Decision(row.during or state, row.event, "", then=row.then, otherwise=row.otherwise)


def command_table_markdown() -> str:
    """The command table as docs/executor.md shows it (a test keeps the two equal)."""
    lines = ["| command | in state | while it runs | done | failed | event | note |",
             "|---|---|---|---|---|---|---|"]
    for r in COMMAND_TABLE:
        lines.append(
            f"| `{r.command.value}` | {', '.join(s.value for s in r.states)} | "
            f"{r.during.value if r.during else 'unchanged'} | {r.then.value if r.then else 'from what it finds'} | "
            f"{r.otherwise.value if r.otherwise else 'unchanged'} | "
            f"`{r.event.value if r.event else ''}` | {r.note} |")
    lines += ["", "| command | refused in | why |", "|---|---|---|"]
    for cmd in Command:
        by_why: dict[str, list[str]] = {}
        for st in ExecState:
            why = _refusal_why(st, cmd, CommandFacts())
            if why is not None:
                by_why.setdefault(why, []).append(st.value)
        if cmd == Command.UPLOAD:
            by_why["no plan loaded"] = ["any, without a plan"]
        for why, states in by_why.items():
            lines.append(f"| `{cmd.value}` | {', '.join(states)} | {why} |")
    return "\n".join(lines) + "\n"
