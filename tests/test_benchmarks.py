"""The benchmark scripts' own wiring (their numbers are measured by running them)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def test_lab_detail_timers_name_functions_that_exist(monkeypatch):
    # --detail patches these by name; a renamed function would only fail in a benchmark run
    mod = _bench_lab(monkeypatch)
    patches = mod._detail_patches()
    assert len(patches) == len(mod.DETAIL)
    for owner, attr, label in patches:
        assert callable(getattr(owner, attr)), label


def _bench_lab(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    spec = importlib.util.spec_from_file_location("bench_lab", BENCH / "lab.py")
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "bench_lab", mod)
    spec.loader.exec_module(mod)
    return mod


def test_lab_shares_pair_each_round_with_its_own_bound(monkeypatch):
    mod = _bench_lab(monkeypatch)
    assert mod.round_shares([2.0, 1.5, 1.8], [6.0, 5.0, 4.5]) == [2.0 / 6.0, 0.3, 0.4]
    with pytest.raises(ValueError, match=r"^1 lab runs against 2 bound runs$"):
        mod.round_shares([1.0], [2.0, 3.0])
