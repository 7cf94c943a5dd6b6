"""The exception root of ``missions.survey``."""

from __future__ import annotations

from missions.errors import MissionsError


class SurveyError(MissionsError):
    """Root of the post-survey errors: a failure at run time (exit code 1).

    Plan files are read by ``missions.plans.planfile``, whose ``PlanFileError`` (exit
    code 2) passes through unchanged.
    """

    exit_code = 1


class SurveyInputError(SurveyError):
    """Bad input: a log, plan or option that cannot be used (exit code 2)."""

    exit_code = 2


class NoSoundingsError(SurveyInputError):
    """The logs hold no valid, positioned sounding to work with."""
