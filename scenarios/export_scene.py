"""``regassist export-scene``: write the composed lab as self-contained MJCF (meshes beside it)
that opens in ``python -m mujoco.viewer``."""

from __future__ import annotations

import argparse
from pathlib import Path

import mujoco
from dm_control.mjcf import export_with_assets

from scenarios import common
from sim.scene import build_scene

NAME = "export-scene"
HELP = "write the composed scene as MJCF with its meshes"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="output file, e.g. DIR/scene.xml")
    p.add_argument("--no-lwr4", action="store_true", help="leave the obstacle arm out")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    common.add_sim_args(p)


def run(args: argparse.Namespace) -> dict:
    out: Path = args.out
    if out.suffix != ".xml":
        raise common.UsageError(f"--out {out}: the file must end in .xml")
    common.check_output_path("--out", out)
    scene = build_scene(common.scene_config(args, with_lwr4=not args.no_lwr4))
    out.parent.mkdir(parents=True, exist_ok=True)
    export_with_assets(scene.mjcf_root, str(out.parent), out.name)
    model = mujoco.MjModel.from_xml_path(str(out))  # proves it is self-contained
    return {"scenario": NAME, "out": str(out), "nbody": model.nbody, "ngeom": model.ngeom,
            "nmesh": model.nmesh, "files": sorted(p.name for p in out.parent.iterdir())}
