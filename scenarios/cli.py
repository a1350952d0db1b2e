"""The ``regassist`` command line. Each scenario module provides NAME, HELP, add_arguments, run.

Exit codes: 0 success; 1 the run failed (physics diverged), its recording is kept, or some runs
of a sweep failed (their rows in results.csv say why); 2 bad input (one line on stderr naming
the value and what is allowed); 3 no OpenGL backend for rendering (or a bad ``MUJOCO_GL``).
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys

import sim  # noqa: F401  (chooses the OpenGL backend before mujoco is imported)
from scenarios import heap
from sim.gl import RenderBackendError, invalid_backend_error

# The scenario modules, and scenarios.common with them, are imported by build_parser(), not
# here: `regassist sweep --jobs N` starts its workers before that second of imports (see main).

# Subcommand modules, in the order `regassist --help` lists them. Each has NAME, HELP,
# add_arguments(parser) and run(args) -> summary dict. Heavy imports (open3d) stay inside run().
SCENARIO_MODULES = (
    "scenarios.scene_demo",
    "scenarios.export_scene",
    "scenarios.register",
    "scenarios.calibrate",
    "scenarios.paper_sim_cli",
    "scenarios.handguide",
    "scenarios.lab",
    "scenarios.lab_ideal",
    "scenarios.sweep",
    "scenarios.reproduce",
)


def _scenario_modules() -> list:
    mods = []
    for name in SCENARIO_MODULES:
        try:
            mods.append(importlib.import_module(name))
        except ModuleNotFoundError as err:
            if err.name != name:  # a real missing dependency inside the module
                raise
    return mods


class OneLineParser(argparse.ArgumentParser):
    """argparse, but errors are one line (no usage dump) and exit code 2."""

    def error(self, message: str):  # noqa: D401
        missing = re.fullmatch(r"argument (--[\w-]+): expected one argument", message)
        if missing:  # argparse reads a value such as -0.2,0.2 as an option
            message += f" (if the value starts with '-', write {missing.group(1)}=VALUE)"
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="regassist",
        description="MuJoCo testbed for a smart registration assistant (Liu et al., CAOS 2017).",
        epilog="Exit codes: 0 ok, 1 run failed (recording kept) or some runs of a sweep did, "
               "2 bad input, 3 no OpenGL.")
    sub = parser.add_subparsers(dest="scenario", metavar="SCENARIO", parser_class=OneLineParser)
    sub.required = True
    for mod in _scenario_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.__doc__)
        mod.add_arguments(p)
        p.set_defaults(_module=mod)
    return parser


def main(argv: list[str] | None = None) -> int:
    """The program: ``argv`` None reads the command line and tunes this process's garbage
    collector (see :mod:`scenarios.heap`); a list (from Python, as the tests call it) does not."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    bad_gl = invalid_backend_error()
    if bad_gl is not None:
        print(f"regassist: error: {bad_gl}", file=sys.stderr)
        return 3
    program = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    passthrough: list[str] = []
    if argv[:1] == ["sweep"]:
        if "--" in argv:  # options after -- go to every swept run
            cut = argv.index("--")
            argv, passthrough = argv[:cut], argv[cut + 1:]
        from scenarios import sweep

        # The workers' imports (~2 s) then overlap this process's own instead of following them.
        sweep.start_workers_early(argv[1:])
        try:
            return _main(argv, passthrough, program)
        finally:
            sweep.discard_early_workers()  # no-op once the sweep has taken them
    return _main(argv, passthrough, program)


def _main(argv: list[str], passthrough: list[str], program: bool = False) -> int:
    from scenarios import common
    from sim.simulation import SimulationError

    parser = build_parser()
    if program:
        heap.freeze_imports()  # every scenario module is imported now
    args = parser.parse_args(argv)
    args.rest = passthrough
    prog = f"regassist {args.scenario}"
    try:
        summary = args._module.run(args)
    except RenderBackendError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; finished results are kept", file=sys.stderr)
        return 130
    except SimulationError as err:
        print(f"{prog}: error: {err} (recording so far kept)", file=sys.stderr)
        return 1
    except (ValueError, OSError) as err:
        text = str(err).splitlines()[0] if str(err) else repr(err)
        print(f"{prog}: error: {text}", file=sys.stderr)
        return 2
    common.emit_summary(summary, getattr(args, "json", False))
    if summary.get("runs_failed"):  # a sweep: the others finished, the failures are rows
        print(f"{prog}: {summary['runs_failed']} of {summary['runs_total']} runs failed; "
              f"see {summary.get('results_csv', 'results.csv')}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
