"""What every scenario shares: argument types, the recording options, scene/sim options, and the
summary printed by ``--json``."""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import math
import os
import sys
from pathlib import Path

import rerun as rr

from sim.camera import RESOLUTIONS, parse_resolution
from sim.depth import XtionNoise
from sim.scene import BoneConfig, SceneConfig
from sim.simulation import SimConfig, TorqueSensorConfig

DEFAULT_OUT_DIR = Path("out")


@contextlib.contextmanager
def set_up_objects_frozen():
    """Inside, the garbage collector leaves the objects that exist on entry alone.

    A simulation loop creates few reference cycles, but every full collection walks all
    tracked objects: after a scene build (dm_control's MJCF tree, the compiled model's
    bindings, Open3D) that is ~150,000, and the collections a 5.6 s lab run triggers took
    0.08 s of its loop (measured with ``gc.callbacks``, docs/performance.md). ``gc.freeze``
    moves them out of the collector's sight; they are handed back on exit, also after an error.
    Objects someone else froze before stay frozen (``gc`` cannot tell them apart), and then
    nothing is frozen here. Python 3.12 starts with objects of its own frozen (375 tuples in
    3.12.1; 3.10, 3.11 and 3.13 start with none), so there this is a no-op and the collections
    stay in the loop.
    """
    if gc.get_freeze_count():  # frozen by the caller: theirs to unfreeze
        yield
        return
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


class UsageError(ValueError):
    """Bad command-line input: printed as one line, exit code 2."""


def positive_float(unit: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number ({unit})") from None
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{text} {unit} must be a positive number")
        return v

    parse.__name__ = f"positive {unit}"
    return parse


def nonneg_float(unit: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number ({unit})") from None
        if not (math.isfinite(v) and v >= 0):
            raise argparse.ArgumentTypeError(f"{text} {unit} must be a number >= 0")
        return v

    return parse


def int_at_least(minimum: int):
    """argparse type: an integer >= ``minimum`` (argparse's error names the option)."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
        if n < minimum:
            raise argparse.ArgumentTypeError(f"{n} must be an integer >= {minimum}")
        return n

    parse.__name__ = f"integer >= {minimum}"
    return parse


def check_output_path(option: str, path: Path | str | None, folder: bool = False) -> None:
    """Raise :class:`UsageError` naming ``option`` if a file (``folder``: files in a folder)
    cannot be written at ``path``: a folder on its way is a file, or the nearest existing
    folder is not writable. Run before anything starts, so a run is not lost for want of a
    place to write its output."""
    if path is None:
        return
    shown = path = Path(path)
    if folder:
        if path.exists() and not path.is_dir():
            raise UsageError(f"{option} {path}: is a file, not a folder")
        path = path / "_"  # a file in it
    elif path.is_dir():
        raise UsageError(f"{option} {path}: is a folder; give a file path")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise UsageError(f"{option} {shown}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise UsageError(f"{option} {shown}: the folder {parent} is not writable")
            return


def resolution(text: str) -> tuple[int, int]:
    try:
        return parse_resolution(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_recording_args(parser: argparse.ArgumentParser) -> None:
    """``--save/--spawn/--connect/--json`` (Rerun's script args plus ``--spawn``). Of Rerun's,
    ``--headless`` is what every run is anyway (no viewer unless ``--spawn``), and ``--serve``
    and ``--stdout`` are refused (:func:`recording_target`)."""
    g = parser.add_argument_group("recording")
    rr.script_add_args(g)
    g.add_argument("--spawn", action="store_true", help="spawn a Rerun viewer and stream to it")
    g.add_argument("--record-hz", type=positive_float("Hz"), default=10.0,
                   help="rate at which depth and cloud are recorded (default 10; the arms and "
                        "plots are recorded at the camera rate)")
    g.add_argument("--max-points", type=int_at_least(1), default=10_000,
                   help="cloud points recorded per camera frame (default 10000)")
    g.add_argument("--json", action="store_true",
                   help="print the run's summary as one JSON line on stdout (nothing else)")


def add_obstacle_args(parser: argparse.ArgumentParser, *, offset: bool = False) -> None:
    """The LWR4+ crossing: speed, where it crosses the line of sight (and how far off it)."""
    parser.add_argument("--obstacle-speed", type=positive_float("m/s"), default=0.2,
                        help="LWR4+ tip speed [m/s] (paper: 0.1-0.4, default 0.2)")
    parser.add_argument("--crossing-height-m", type=positive_float("m"), default=0.25,
                        help="where the tip crosses the line of sight, from the bone [m] "
                             "(default 0.25, 0.85 m from the camera: inside the sensor's range)")
    if offset:
        parser.add_argument("--crossing-offset-m", type=nonneg_float("m"), default=0.0,
                            help="closest distance of the tip's line to the line of sight [m] "
                                 "(default 0; the LWR4+ reaches lines up to about 0.2 m off at "
                                 "the default height, a farther one is refused)")


def add_sim_args(parser: argparse.ArgumentParser, *, bone: bool = True) -> None:
    g = parser.add_argument_group("simulation")
    g.add_argument("--seed", type=int_at_least(0), default=0,
                   help="seed for every random draw, an integer >= 0 (default 0)")
    g.add_argument("--physics-hz", type=positive_float("Hz"), default=500.0,
                   help="physics rate [Hz], at least 500 (default 500)")
    g.add_argument("--control-hz", type=positive_float("Hz"), default=100.0,
                   help="controller rate [Hz], a divisor of --physics-hz (default 100)")
    g.add_argument("--depth-hz", type=positive_float("Hz"), default=30.0,
                   help="depth camera rate [Hz], at most --control-hz (default 30, the Xtion's)")
    g.add_argument("--resolution", type=resolution, default=(640, 480),
                   help=f"depth mode: {', '.join(RESOLUTIONS)} (default 640x480)")
    g.add_argument("--noise", choices=["none", "xtion"], default="xtion",
                   help="depth noise model (default xtion)")
    g.add_argument("--camera-distance-m", type=positive_float("m"), default=1.1,
                   help="camera to bone centre in home, 1.0-1.2 m (default 1.1)")
    if bone:
        g.add_argument("--bone", type=Path, default=None,
                       help="target mesh (STL/OBJ/PLY) instead of the knee phantom")
        g.add_argument("--bone-units", choices=["m", "mm"], default=None,
                       help="units of --bone (required with it)")


def scene_config(args: argparse.Namespace, **overrides) -> SceneConfig:
    bone = BoneConfig()
    if getattr(args, "bone", None) is not None:
        if args.bone_units is None:
            raise UsageError(f"--bone {args.bone} needs --bone-units; allowed: m, mm")
        bone = BoneConfig(path=args.bone, units=args.bone_units)
    w, h = args.resolution
    return SceneConfig(camera_distance_m=args.camera_distance_m, bone=bone,
                       offscreen_size=(w, h), **overrides)


def sim_config(args: argparse.Namespace, **overrides) -> SimConfig:
    noise = XtionNoise(enabled=args.noise == "xtion")
    kw = dict(physics_hz=args.physics_hz, control_hz=args.control_hz, depth_hz=args.depth_hz,
              resolution=args.resolution, seed=args.seed, depth_noise=noise,
              torque_sensor=TorqueSensorConfig())
    kw.update(overrides)
    return SimConfig(**kw)


def recording_target(args: argparse.Namespace, scenario: str) -> dict:
    """Where the recording goes. Headless runs (no --spawn/--connect) save by default."""
    if getattr(args, "stdout", False):
        raise UsageError("--stdout is not supported: stdout carries the --json summary; "
                         "use --save PATH.rrd")
    if getattr(args, "serve", False):
        raise UsageError("--serve is not supported: a run ends when its loop does; use "
                         "--spawn, --connect [--url URL] or --save PATH.rrd")
    if getattr(args, "headless", False) and args.spawn:
        raise UsageError("--headless and --spawn contradict each other; give one")
    save = Path(args.save) if args.save else None
    connect = args.url if args.connect or args.url else None
    if args.connect and not args.url:
        connect = "rerun+http://127.0.0.1:9876/proxy"
    if save is None and not args.spawn and connect is None:
        save = DEFAULT_OUT_DIR / f"{scenario}.rrd"
    if save is not None:
        if save.suffix != ".rrd":
            raise UsageError(f"--save {save}: the file must end in .rrd")
        check_output_path("--save" if args.save else "the default --save", save)
        save.parent.mkdir(parents=True, exist_ok=True)
    return {"save_path": save, "spawn": args.spawn, "connect": connect}


def emit_summary(summary: dict, as_json: bool) -> None:
    """``--json``: one line of JSON on stdout. Otherwise a readable table on stdout."""
    if as_json:
        sys.stdout.write(json.dumps(summary, default=_jsonable, allow_nan=False) + "\n")
        return
    width = max(len(k) for k in summary)
    tables = {}
    for k, v in summary.items():
        if isinstance(v, list) and v and all(isinstance(r, dict) for r in v):
            tables[k] = v  # e.g. the lab's per-planner runs: printed as a table below
            continue
        print(f"{k:<{width}}  {_fmt(v)}")
    for name, rows in tables.items():
        print(f"\n{name}:")
        keys = list(dict.fromkeys(k for r in rows for k in r))
        cells = [[_fmt(r.get(k)) for r in rows] for k in keys]
        kw = max(len(k) for k in keys)
        cw = max(len(c) for row in cells for c in row)
        for k, row in zip(keys, cells, strict=True):
            print(f"  {k:<{kw}}  " + "  ".join(f"{c:>{cw}}" for c in row))


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _jsonable(x):
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"cannot serialise {type(x).__name__}")
