"""The benchmark scripts' own wiring (their numbers are measured by running them)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def test_lab_detail_timers_name_functions_that_exist(monkeypatch):
    # --detail patches these by name; a renamed function would only fail in a benchmark run
    monkeypatch.syspath_prepend(str(BENCH))
    spec = importlib.util.spec_from_file_location("bench_lab", BENCH / "lab.py")
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "bench_lab", mod)
    spec.loader.exec_module(mod)
    patches = mod._detail_patches()
    assert len(patches) == len(mod.DETAIL)
    for owner, attr, label in patches:
        assert callable(getattr(owner, attr)), label
