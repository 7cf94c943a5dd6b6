"""The ``missions`` package's exception root.

Bad input (a file, field or value the user can fix) carries ``exit_code = 2``;
failures at run time carry ``exit_code = 1``. The ``riverine`` dispatcher prints
the message and exits with the code, so messages name the input, the field and
the value.
"""

from __future__ import annotations

from drivers.shared.errors import RiverineError


class MissionsError(RiverineError):
    """Every error raised by ``missions`` (below the one root, ``RiverineError``)."""

    exit_code = 1


class BadInputError(MissionsError):
    """Something the user gave (a file, a field, a value) is wrong."""

    exit_code = 2

    def __init__(self, source: str, field: str, message: str) -> None:
        self.source = source
        self.field = field
        super().__init__(f"{source}: {field}: {message}")


class MapError(BadInputError):
    """The map cannot be read or does not describe one body of water."""


class PlanFileError(BadInputError):
    """A plan file is unreadable or breaks docs/contracts.md."""


class PlanningError(MissionsError):
    """The planner could not produce a legal path (a bug or an impossible map)."""
