"""After the run: depth map with uncertainty, coverage achieved, and a plan for the gaps.

Reads the recorder's MCAP logs by the contract in ``docs/contracts.md`` (with the
``mcap`` package, never through ``onboard``) and the plan files of ``missions``.
This package's ``__init__`` and ``errors`` import only the standard library so that
the CLI can register ``riverine survey`` without loading numpy or scipy.
"""
