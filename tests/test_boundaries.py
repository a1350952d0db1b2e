"""Perception and controllers never read the simulator's ground truth (the brief, DESIGN.md §1).

They see what a real system sees: depth frames, joint encoders and torque sensors, the robots'
published data and their own kinematic model, all passed in by the scenarios. So of ``sim`` they
may import only the modules below, none of which holds simulator state, and nothing of
``scenarios``. MuJoCo itself stays in ``sim/``, except for the one controller that builds the
robot's own kinematic model for mink. The rules are checked on the source (every import
statement, function-level ones included) and on what importing the packages loads.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("perception", "controllers")

# What of sim a real system also has, and why it may be imported.
ALLOWED_SIM = {
    "sim.meshes": "mesh file readers and checks (a bone model is read from a file)",
    "sim._open3d": "Open3D imported safely (libusb preload, thread count)",
    "sim.robots": "the robots' published data and asset paths (the controller's own model)",
}
# Modules outside sim/ that may import MuJoCo, and why.
MUJOCO_ALLOWED = {
    "controllers/ik_mink.py": "mink solves on a MuJoCo model of the robot itself",
}
MUJOCO_MODULES = ("mujoco", "dm_control")
# What importing both packages may load of sim: the allowed modules and the package itself
# (whose __init__ selects the GL backend through sim.gl).
LOADABLE_SIM = {"sim", "sim.gl", *ALLOWED_SIM}


def imported_modules(source: str, package: str) -> list[tuple[int, str]]:
    """(line, module) of every import in ``source`` (a module of ``package``), relative ones
    resolved; ``from a import b`` yields ``a.b`` as well as ``a``, since ``b`` may be a
    module."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # from . import x (level 1) is relative to the module's package
                parts = package.split(".")
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            found.append((node.lineno, base))
            found += [(node.lineno, f"{base}.{a.name}") for a in node.names]
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and getattr(node.func, "attr", getattr(node.func, "id", None))
              in ("import_module", "__import__")):
            found.append((node.lineno, node.args[0].value))  # importlib.import_module("...")
    return found


def violations(source: str, rel_path: str) -> list[str]:
    """The boundary rules broken by ``source``, the module at ``rel_path`` (e.g.
    ``perception/tracking.py``), one message each."""
    package = ".".join(rel_path.split("/")[:-1])  # the module's package, dotted
    out = []
    for line, mod in imported_modules(source, package):
        top = mod.split(".")[0]
        where = f"{rel_path}:{line}"
        if top == "scenarios":
            out.append(f"{where} imports {mod}: {package} must not depend on scenarios")
        elif top == "sim" and mod != "sim" and ".".join(mod.split(".")[:2]) not in ALLOWED_SIM:
            out.append(f"{where} imports {mod}; of sim, {package} may import only "
                       f"{', '.join(sorted(ALLOWED_SIM))}")
        elif top in MUJOCO_MODULES and rel_path not in MUJOCO_ALLOWED:
            out.append(f"{where} imports {mod}: MuJoCo belongs in sim/ (allowed only in "
                       f"{', '.join(sorted(MUJOCO_ALLOWED))})")
    return out


def _modules() -> list[str]:
    return sorted(str(p.relative_to(ROOT)) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


@pytest.mark.parametrize("rel_path", _modules())
def test_module_keeps_to_the_boundary(rel_path):
    assert violations((ROOT / rel_path).read_text(), rel_path) == []


def test_every_module_was_found():
    names = _modules()
    assert "perception/tracking.py" in names and "controllers/escape.py" in names
    assert len(names) >= 20


@pytest.mark.parametrize(("source", "expected"), [
    ("from sim.truth import GroundTruth\n",
     "perception/x.py:1 imports sim.truth; of sim, perception may import only sim._open3d, "
     "sim.meshes, sim.robots"),
    ("from sim import truth\n",
     "perception/x.py:1 imports sim.truth; of sim, perception may import only sim._open3d, "
     "sim.meshes, sim.robots"),
    ("def f():\n    import sim.simulation as s\n",
     "perception/x.py:2 imports sim.simulation; of sim, perception may import only sim._open3d, "
     "sim.meshes, sim.robots"),
    ("import sim.truth as t\n",
     "perception/x.py:1 imports sim.truth; of sim, perception may import only sim._open3d, "
     "sim.meshes, sim.robots"),
    ("from sim import *\n",
     "perception/x.py:1 imports sim.*; of sim, perception may import only sim._open3d, "
     "sim.meshes, sim.robots"),
    ("import importlib\nm = importlib.import_module(\"sim.simulation\")\n",
     "perception/x.py:2 imports sim.simulation; of sim, perception may import only sim._open3d, "
     "sim.meshes, sim.robots"),
    ("from scenarios.lab import PlannerRun\n",
     "perception/x.py:1 imports scenarios.lab: perception must not depend on scenarios"),
    ("import mujoco\n",
     "perception/x.py:1 imports mujoco: MuJoCo belongs in sim/ (allowed only in "
     "controllers/ik_mink.py)"),
])
def test_a_forbidden_import_is_named(source, expected):
    assert expected in violations(source, "perception/x.py")


def test_allowed_imports_pass():
    source = ("from sim.meshes import load_mesh\nfrom sim._open3d import o3d\n"
              "from . import transforms\nfrom .icp import IcpTarget\nimport numpy as np\n")
    assert violations(source, "perception/x.py") == []
    assert ("perception.transforms" in
            [m for _, m in imported_modules(source, "perception")])
    assert violations("import mujoco\n", "controllers/ik_mink.py") == []


def test_importing_the_packages_loads_no_simulator_state():
    mods = [p[:-3].replace("/", ".") for p in _modules() if not p.endswith("__init__.py")]
    code = ("import sys\n" + "".join(f"import {m}\n" for m in mods)
            + "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'scenarios'\n"
            f"             or (m.split('.')[0] == 'sim' and m not in {sorted(LOADABLE_SIM)!r}))\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == ""
