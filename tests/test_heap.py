"""The ``regassist`` program freezes its imports out of the cycle collector (scenarios.heap);
Python code calling ``cli.main(argv)`` keeps its collector as it was."""

import gc
import json
import subprocess
import sys

from scenarios.cli import main

_PROBE = """
import atexit, gc, sys
atexit.register(lambda: print("frozen", gc.get_freeze_count(), file=sys.stderr))
sys.argv = ["regassist", *sys.argv[1:]]
from scenarios.cli import main
raise SystemExit(main())
"""


def test_the_program_freezes_its_imports_and_still_exits_cleanly():
    proc = subprocess.run([sys.executable, "-c", _PROBE, "lab-ideal", "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["scenario"] == "lab-ideal"  # nothing else on stdout
    frozen = int(proc.stderr.split("frozen")[-1])
    assert frozen > 10_000  # the imports' objects (~110,000 here)


def test_main_called_from_python_leaves_the_collector_alone(capsys):
    before = gc.get_freeze_count()
    assert main(["lab-ideal", "--json"]) == 0
    assert gc.get_freeze_count() == before


def test_a_sweep_worker_freezes_its_warm_up_imports():
    probe = ("import gc; from scenarios import sweep; sweep._warm_up(); "
             "print(gc.get_freeze_count())")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout.split()[-1]) > 10_000
