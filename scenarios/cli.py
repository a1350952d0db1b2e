"""The ``regassist`` command line. Each scenario module provides NAME, HELP, add_arguments, run.

Exit codes: 0 success; 1 the run failed (physics diverged), its recording is kept; 2 bad input
(one line on stderr naming the value and what is allowed); 3 no OpenGL backend for rendering.
"""

from __future__ import annotations

import argparse
import os
import sys

import sim  # noqa: F401  (chooses the OpenGL backend before mujoco is imported)
from scenarios import common, export_scene, scene_demo
from sim.gl import RenderBackendError
from sim.simulation import SimulationError

SCENARIOS = [scene_demo, export_scene]


class OneLineParser(argparse.ArgumentParser):
    """argparse, but errors are one line (no usage dump) and exit code 2."""

    def error(self, message: str):  # noqa: D401
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="regassist", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="scenario", metavar="SCENARIO", parser_class=OneLineParser)
    sub.required = True
    for mod in SCENARIOS:
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.__doc__)
        mod.add_arguments(p)
        p.set_defaults(_module=mod)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    prog = f"regassist {args.scenario}"
    try:
        summary = args._module.run(args)
    except RenderBackendError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 3
    except SimulationError as err:
        print(f"{prog}: error: {err} (recording so far kept)", file=sys.stderr)
        return 1
    except (ValueError, OSError) as err:
        print(f"{prog}: error: {str(err).splitlines()[0] if str(err) else err!r}",
              file=sys.stderr)
        return 2
    common.emit_summary(summary, getattr(args, "json", False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
