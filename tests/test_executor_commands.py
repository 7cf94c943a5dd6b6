"""The executor's commands, row by row of the command table (onboard/executor/machine.py).

The pure table first (every state x every command x the facts it reads), then the
executor itself: in every state the table refuses a command, the command raises a
clear ``CommandRefused``, announces it, changes no state and sends nothing. That part
drives :class:`MissionExecutor` on a stand-in link (a mock: a refusal must be decided
before anything touches the link, so any call on it fails the test).
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
from pathlib import Path
from typing import Any

import pytest

from onboard.common.config import Config
from onboard.common.event_kinds import EventKind
from onboard.executor import CommandRefused, MissionExecutor
from onboard.executor.machine import (
    COMMAND_TABLE,
    IN_PROGRESS,
    Command,
    CommandFacts,
    Decision,
    ExecState,
    Refusal,
    attached,
    command_table_markdown,
    leg_failed,
    on_command,
    on_item_reached,
)

S = ExecState
C = Command
FACTS = [CommandFacts(plan_loaded=p, armed=a) for p, a in itertools.product([True, False], repeat=2)]

#: What each command may do, spelled out again by hand (the table must say the same):
#: (command, state) -> (state while it runs, state when done, state when it failed).
ALLOWED: dict[tuple[Command, ExecState], tuple[ExecState, ExecState | None, ExecState]] = {
    **{(C.LOAD, s): (s, S.LOADED, s) for s in (S.IDLE, S.LOADED, S.READY, S.ABORTED, S.COMPLETE)},
    **{(C.UPLOAD, s): (s, S.READY, S.LOADED) for s in (S.IDLE, S.LOADED, S.READY, S.ABORTED, S.COMPLETE)},
    (C.START, S.READY): (S.STARTING, S.RUNNING, S.READY),
    (C.PAUSE, S.RUNNING): (S.RUNNING, S.PAUSED, S.RUNNING),
    **{(C.RESUME, s): (s, S.RUNNING, s) for s in (S.PAUSED, S.OVERRIDDEN, S.INTERRUPTED)},
    **{(C.ABORT, s): (s, S.ABORTED, s) for s in (S.STARTING, S.RUNNING, S.PAUSED, S.OVERRIDDEN,
                                                 S.INTERRUPTED)},
    (C.ATTACH, S.IDLE): (S.IDLE, None, S.IDLE),
}


@pytest.mark.parametrize("facts", FACTS)
@pytest.mark.parametrize("command", list(Command))
@pytest.mark.parametrize("state", list(ExecState))
def test_every_command_in_every_state(state: ExecState, command: Command, facts: CommandFacts) -> None:
    d = on_command(state, command, facts)
    allowed = ALLOWED.get((command, state))
    if command == C.UPLOAD and not facts.plan_loaded:
        allowed = None
    if allowed is None:
        assert isinstance(d, Refusal), (state, command, d)
        assert (d.command, d.state) == (command, state)
        assert d.why and d.message == f"{command.value} refused: {d.why} (state {state.value})"
        return
    assert isinstance(d, Decision), (state, command, d)
    during, done, failed = allowed
    assert d.state == during
    assert d.failed().state == failed
    if done is not None:
        assert d.done().state == done


def test_the_refusals_say_why() -> None:
    why = {(c, s): r.why for c in Command for s in ExecState
           if isinstance(r := on_command(s, c, CommandFacts()), Refusal)}
    assert why[(C.START, S.IDLE)] == "no plan loaded"
    assert why[(C.START, S.LOADED)] == "the plan is not uploaded"
    assert why[(C.START, S.RUNNING)] == "a mission is already in progress"
    assert "load the plan again" in why[(C.START, S.COMPLETE)]
    assert "load the plan again" in why[(C.START, S.ABORTED)]
    assert why[(C.PAUSE, S.PAUSED)] == "the mission is not running"
    assert why[(C.RESUME, S.RUNNING)] == "nothing to resume"
    assert why[(C.ABORT, S.READY)] == "no mission in progress"
    for s in IN_PROGRESS:
        assert why[(C.LOAD, s)] == "a mission is in progress; abort it first"
    r = on_command(S.LOADED, C.UPLOAD, CommandFacts(plan_loaded=False))
    assert isinstance(r, Refusal) and r.why == "no plan loaded"


def test_resume_at_the_same_item_only_when_paused_and_armed() -> None:
    for state, armed, event in [(S.PAUSED, True, EventKind.RESUMED), (S.PAUSED, False, EventKind.RESEATED),
                                (S.OVERRIDDEN, True, EventKind.RESEATED),
                                (S.INTERRUPTED, True, EventKind.RESEATED)]:
        d = on_command(state, C.RESUME, CommandFacts(armed=armed))
        assert isinstance(d, Decision) and d.event == event, (state, armed)


def test_the_done_state_carries_the_commands_event() -> None:
    for (command, state), (_, done, _) in ALLOWED.items():
        d = on_command(state, command, CommandFacts(armed=True))
        assert isinstance(d, Decision)
        if done is not None:
            assert d.done().event == d.event
            assert d.failed().event is None


def test_a_reattach_takes_its_state_from_the_record_and_the_vehicle() -> None:
    from onboard.executor.machine import VehicleView
    v = VehicleView(armed=True, mode=10, mission_state=3, mission_seq=2)
    assert attached(S.READY, on_vehicle=True, v=v).state == S.READY
    assert attached(S.READY, on_vehicle=False, v=v).state == S.LOADED
    assert attached(S.LOADED, on_vehicle=True, v=v).state == S.READY
    d = attached(S.RUNNING, on_vehicle=False, v=v)
    assert (d.state, d.event) == (S.INTERRUPTED, EventKind.INTERRUPTED)
    assert d.why == "the mission is no longer on the vehicle"
    assert attached(S.RUNNING, on_vehicle=True, v=v).state == S.RUNNING


def test_item_reached_completes_or_puts_up_the_next_leg() -> None:
    kw: dict[str, Any] = {"n_items": 20, "leg_last_item": 9, "last_leg": False, "current_leg": True}
    d = on_item_reached(S.RUNNING, index=19, **kw)
    assert d is not None and (d.state, d.event) == (S.COMPLETE, EventKind.COMPLETED)
    d = on_item_reached(S.RUNNING, index=9, **kw)
    assert d is not None and (d.state, d.event) == (S.RUNNING, EventKind.LEG)
    assert on_item_reached(S.RUNNING, index=9, **{**kw, "current_leg": False}) is None, "the last leg's"
    assert on_item_reached(S.RUNNING, index=9, **{**kw, "last_leg": True}) is None
    assert on_item_reached(S.RUNNING, index=5, **kw) is None
    for s in ExecState:
        if s != S.RUNNING:
            assert on_item_reached(s, index=19, **kw) is None, s
    d = leg_failed("leg 2 of 3 could not be started: x")
    assert (d.state, d.event) == (S.INTERRUPTED, EventKind.INTERRUPTED)


def test_the_docs_command_table_is_the_codes() -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "executor.md").read_text(encoding="utf-8")
    assert command_table_markdown() in doc, "docs/executor.md: paste command_table_markdown()'s output"
    assert {r.command for r in COMMAND_TABLE} == set(Command)


# -- the executor carries the refusals out: nothing changes, nothing is sent ---------------

class _NoLink:
    """A link that fails the test if a refused command touches it (a mock, see above)."""

    reboots = 0
    connected = True

    def __getattr__(self, name: str) -> Any:
        raise AssertionError(f"a refused command used the link: {name}")


def _executor(tmp_path: Path) -> MissionExecutor:
    cfg = Config()
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, dir=str(tmp_path)))
    return MissionExecutor(_NoLink(), cfg)  # type: ignore[arg-type]


async def _call(ex: MissionExecutor, command: Command, plan: Path) -> Any:
    if command == C.LOAD:
        return await ex.load(plan)
    return await getattr(ex, command.value)()


@pytest.mark.parametrize("state", list(ExecState))
async def test_a_refused_command_changes_nothing_and_sends_nothing(tmp_path: Path, state: ExecState) -> None:
    ex = _executor(tmp_path)
    ex._hb = lambda: None  # type: ignore[method-assign]  # no heartbeat: not armed
    events = ex.events.subscribe()
    refused = [c for c in Command if isinstance(on_command(state, c, CommandFacts(plan_loaded=False)), Refusal)]
    assert refused
    for command in refused:
        ex.state = state  # put there by hand: only this test may
        with pytest.raises(CommandRefused, match=f"^{command.value} refused: .+ \\(state {state.value}\\)$"):
            await asyncio.wait_for(_call(ex, command, tmp_path / "none.plan"), 30)
        assert ex.state == state, command
        assert ex.plan is None and ex.record is None
        ev = events.get_nowait()
        assert (ev.kind, ev.data["command"], ev.data["state"]) == (EventKind.COMMAND_REFUSED, command.value,
                                                                   state.value)
    assert not (tmp_path / "executor").exists(), "nothing written"
