"""Stopping a child process (the simulator, ArduPilot's SITL): one helper for both harnesses."""

from __future__ import annotations

import signal
import subprocess


def terminate(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> int:
    """SIGTERM, and SIGKILL if it is still there after ``timeout_s``; returns the exit status."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return int(proc.returncode)
