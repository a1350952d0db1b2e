"""``regassist lab-ideal``: the lab crossing with an ideal camera (:mod:`scenarios.lab_kinematic`).

The lab's geometry and planners without the arm, perception or rendering: the exact nearest point
of the LWR4+ tool and its angular velocity, ``--reaction-delay-s`` late, and a camera turning at
exactly ``--camera-speed-dps``. A run (static and paper) takes 0.1-0.4 s (measured), so
``regassist sweep lab-ideal`` maps what a planner could reach over speeds, heights, camera
speeds and delays before the lab runs it for real.
"""

from __future__ import annotations

import argparse

from scenarios import common
from scenarios.lab import planners_list

NAME = "lab-ideal"
HELP = "the lab crossing with an ideal camera: what a planner allows without the arm"


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_obstacle_args(p, offset=True)
    p.add_argument("--camera-speed-dps", type=common.positive_float("deg/s"), default=15.0,
                   help="camera angular speed about the target [deg/s] (paper: 15)")
    p.add_argument("--camera-distance-m", type=common.positive_float("m"), default=1.1,
                   help="camera to target [m] (default 1.1, the lab's)")
    p.add_argument("--planners", type=planners_list, default=("static", "paper"),
                   help="comma list; the first is the baseline of 'ratio' (default static,paper)")
    p.add_argument("--reaction-delay-s", type=common.nonneg_float("s"), default=0.0,
                   help="the planner sees the obstacle this late [s] (default 0)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line")


# The model's fields as this command's options (errors name what the user typed).
OPTIONS = {"speed_mps": "--obstacle-speed", "crossing_height_m": "--crossing-height-m",
           "crossing_offset_m": "--crossing-offset-m", "camera_distance_m": "--camera-distance-m",
           "camera_speed_dps": "--camera-speed-dps", "reaction_delay_s": "--reaction-delay-s"}


def config(args: argparse.Namespace):
    from scenarios.lab_kinematic import LabKinematicConfig

    try:
        return LabKinematicConfig(
            speed_mps=args.obstacle_speed, crossing_height_m=args.crossing_height_m,
            crossing_offset_m=args.crossing_offset_m, camera_distance_m=args.camera_distance_m,
            camera_speed_dps=args.camera_speed_dps, reaction_delay_s=args.reaction_delay_s)
    except ValueError as err:
        message = str(err)
        for field, option in OPTIONS.items():
            message = message.replace(field, option)
        raise ValueError(message) from None


def validate(args: argparse.Namespace) -> None:
    """Raise ValueError naming the bad value (a sweep calls this before any run)."""
    config(args)


def run(args: argparse.Namespace) -> dict:
    from scenarios.lab_kinematic import compare

    cfg = config(args)
    result = compare(cfg, tuple(args.planners))
    return {
        "scenario": NAME,
        "obstacle_speed_mps": cfg.speed_mps,
        "crossing_height_m": cfg.crossing_height_m,
        "crossing_offset_m": cfg.crossing_offset_m,
        "camera_distance_m": cfg.camera_distance_m,
        "camera_speed_dps": cfg.camera_speed_dps,
        "reaction_delay_s": cfg.reaction_delay_s,
        "runs": [{"planner": p, **m} for p, m in result.items()],
    }
