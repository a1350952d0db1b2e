"""Shared by the benchmark scripts: run on one core, as the speed targets are stated."""

from __future__ import annotations

import os


def pin_to_cpu0() -> str:
    """Pin this process (and the threads it starts later) to CPU 0 where the OS allows it;
    returns what happened, for the report's header."""
    try:
        os.sched_setaffinity(0, {0})
    except (AttributeError, OSError):
        return "not pinned"
    return "pinned to CPU 0"
