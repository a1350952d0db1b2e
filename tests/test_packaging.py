"""What the install must provide on a bare machine."""

import importlib.metadata as md

import pytest
from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet

from perception._open3d import o3d


def test_open3d_imports_with_bundled_libusb():
    # The machine has no system libusb-1.0.so.0; perception._open3d preloads the wheel's copy.
    assert o3d().__version__.startswith("0.20")


PINNED = ("mujoco", "dm-control", "mink", "rerun-sdk", "scipy", "matplotlib")


def _requirements() -> list[Requirement]:
    return [Requirement(r) for r in md.requires("regassist") or []]


def _applying(name: str, python_version: str | None = None, extra: str = "") -> list[Requirement]:
    """The requirements on ``name`` that apply to this interpreter (or ``python_version``),
    of the core set or, with ``extra``, of that extra."""
    env = {"extra": extra, **({"python_version": python_version} if python_version else {})}
    return [r for r in _requirements() if r.name == name
            and (r.marker is None or r.marker.evaluate(env))
            and (bool(extra) == ("extra" in str(r.marker)))]


# The minor versions the package declares (requires-python), of those that exist.
PYTHONS = [v for v in (f"3.{m}" for m in range(8, 16))
           if SpecifierSet(md.metadata("regassist")["Requires-Python"]).contains(f"{v}.0")]


def test_the_declared_pythons_are_3_10_to_3_12():
    assert PYTHONS == ["3.10", "3.11", "3.12"]


@pytest.mark.parametrize("python_version", PYTHONS)
def test_each_python_gets_one_bounded_pin_per_core_dependency(python_version):
    for name, extra in [(n, "") for n in PINNED] + [("ray", "ray")]:
        (req,) = _applying(name, python_version, extra)
        assert any(s.operator in ("~=", "<", "==") for s in req.specifier), str(req)


def test_the_installed_versions_are_the_pinned_ones():
    for name in PINNED:
        (req,) = _applying(name)
        assert req.specifier.contains(md.version(name)), (str(req), md.version(name))


def test_console_script_is_installed():
    eps = md.entry_points(group="console_scripts")
    assert any(ep.name == "regassist" and ep.value == "scenarios.cli:main" for ep in eps)


def test_open3d_leaves_plotly_and_dash_until_they_are_used():
    import subprocess
    import sys

    code = """
import sys
from perception._open3d import o3d
lib = o3d()
assert "dash" not in sys.modules and "plotly" not in sys.modules, "imported with Open3D"
pcd = lib.geometry.PointCloud(lib.utility.Vector3dVector([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
fig = lib.visualization.get_plotly_fig([pcd])
assert type(fig).__module__.startswith("plotly"), type(fig)
assert "dash" in sys.modules
assert callable(lib.visualization.draw_plotly)  # the function, not the module, as before
assert lib.visualization.get_plotly_fig([pcd]) is not fig  # the real one, called again
from open3d.visualization.draw_plotly import get_point_object  # the module's other names
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.strip() == "ok", out.stderr
    # Any other name of the module loads the real one too.
    other = code.split("fig = ")[0] + """
from open3d.visualization.draw_plotly import get_point_object
assert "dash" in sys.modules and callable(lib.visualization.draw_plotly)
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", other], capture_output=True, text=True)
    assert out.stdout.strip() == "ok", out.stderr


@pytest.mark.parametrize(("value", "expected"), [("1", "1"), ("", "2"), (
    "0", "REGASSIST_OPEN3D_THREADS='0' must be a positive integer (threads Open3D may use), or "
    "unset for Open3D's default"), ("two", "REGASSIST_OPEN3D_THREADS='two' must be a positive")])
def test_open3d_threads_follow_the_environment(value, expected):
    import os
    import subprocess
    import sys

    code = """
from perception._open3d import o3d
try:
    print(o3d().utility.get_max_threads())
except ValueError as err:
    print(err)
"""
    env = {**os.environ, "REGASSIST_OPEN3D_THREADS": value}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    if expected == "2":  # unset: Open3D's default, a thread per CPU
        expected = str(len(os.sched_getaffinity(0)))
    assert out.stdout.strip().startswith(expected), out.stdout + out.stderr
