"""What the install must provide on a bare machine."""

import importlib.metadata as md
import sys
from pathlib import Path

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

# `make` installs this file without dependencies; its markers say for which Pythons (3.13).
NO_DEPS_FILE = Path(__file__).resolve().parents[1] / "requirements" / "dm-control-no-deps.txt"


def _no_deps_requirements() -> list[Requirement]:
    lines = (ln.split("#")[0].strip() for ln in NO_DEPS_FILE.read_text().splitlines())
    return [Requirement(ln) for ln in lines if ln]


def _no_deps_applying(python_version: str | None = None) -> list[Requirement]:
    """The no-deps file's requirements that apply to this interpreter (or ``python_version``)."""
    env = {"python_version": python_version} if python_version else None
    return [r for r in _no_deps_requirements() if r.marker is None or r.marker.evaluate(env)]


# The first declared Python that takes dm-control from that file.
NO_DEPS_FROM = next(v for v in PYTHONS if _no_deps_applying(v))


def _pins(name: str, python_version: str | None = None, extra: str = "") -> list[Requirement]:
    """What pins ``name`` for that Python (None: this one): pyproject.toml and the no-deps
    file."""
    reqs = _applying(name, python_version, extra)
    if not extra:
        reqs += [r for r in _no_deps_applying(python_version) if r.name == name]
    return reqs


def test_the_declared_pythons_are_3_10_to_3_13():
    assert PYTHONS == ["3.10", "3.11", "3.12", "3.13"]


@pytest.mark.parametrize("python_version", PYTHONS)
def test_each_python_gets_one_bounded_pin_per_core_dependency(python_version):
    for name, extra in [(n, "") for n in PINNED] + [("ray", "ray")]:
        (req,) = _pins(name, python_version, extra)
        assert any(s.operator in ("~=", "<", "==") for s in req.specifier), str(req)


def test_the_installed_versions_are_the_pinned_ones():
    for name in PINNED:
        (req,) = _pins(name)
        assert req.specifier.contains(md.version(name)), (str(req), md.version(name))


def test_python_3_13_gets_the_same_dm_control_without_labmaze():
    (pin,) = _no_deps_requirements()
    (exact,) = pin.specifier  # --no-deps: no resolver picks a release that suits our MuJoCo
    assert (pin.name, exact.operator) == ("dm-control", "==")
    (pyproject_pin,) = _applying("dm-control", "3.12")
    assert pyproject_pin.specifier.contains(exact.version), (str(pin), str(pyproject_pin))
    assert not _applying("dm-control", NO_DEPS_FROM) and not _applying("labmaze", NO_DEPS_FROM)
    installed = md.version("dm-control")
    (mine,) = _pins("dm-control")  # this Python's pin: from that file, or the one pip resolved
    if mine.specifier.contains(exact.version):  # (3.11/3.12: the file must name that release)
        assert installed == exact.version, (installed, str(pin))
    # The installed dm-control's requirements but labmaze hold in this venv. For the pinned
    # release, each applies to 3.13 too (as dm-control states it, or by regassist's own pin, as
    # for mujoco and numpy).
    env = {"extra": "", "python_version": NO_DEPS_FROM}
    own = [r for r in _requirements() if r.marker is None or r.marker.evaluate(env)]
    for theirs in (Requirement(r) for r in md.requires("dm-control")):
        if (theirs.marker is not None and "extra" in str(theirs.marker)) \
                or theirs.name == "labmaze":
            continue
        assert theirs.specifier.contains(md.version(theirs.name), prereleases=True), \
            (f"dm-control {installed} requires {theirs}", md.version(theirs.name))
        if installed != exact.version:
            continue
        ours = [r for r in own if r.name == theirs.name]
        assert ours, f"{theirs} is not required on Python {NO_DEPS_FROM}"
        if NO_DEPS_FROM in str(ours[0].marker):  # only there for dm-control: copied as stated
            assert ours[0].specifier == theirs.specifier, (str(ours[0]), str(theirs))


def test_console_script_is_installed():
    eps = md.entry_points(group="console_scripts")
    assert any(ep.name == "regassist" and ep.value == "scenarios.cli:main" for ep in eps)


def test_open3d_leaves_plotly_and_dash_until_they_are_used():
    import subprocess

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
