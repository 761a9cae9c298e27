"""`sp-motion` command line.

Each subcommand lives in its own module that defines ``add_arguments(parser)`` and
``run(args) -> int``; this file only wires them up and turns library errors into one line.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys

# name -> (module, one-line help). Modules are imported lazily so `sp-motion plan` does not
# pay for torch and `sp-motion train` does not pay for placo.
COMMANDS: dict[str, tuple[str, str]] = {
    "plan": ("sp_motion.commands.plan", "plan a timed pick for a 3D grasp"),
    "demo": ("sp_motion.commands.demo", "run the full RGB-D -> pick plan demo on the bundled scene"),
    "pick-all": ("sp_motion.commands.pick_all", "plan picking every tuber of an RGB-D frame into the crate"),
    "execute": ("sp_motion.commands.execute", "stream a plan to a Franka arm (libfranka)"),
    "trials": ("sp_motion.commands.trials", "closed-loop pick trials in physics, success by shape class"),
    "sweep": ("sp_motion.commands.sweep", "physics trials over a grid of config values (Ray), best config"),
    "detect": ("perception.commands.detect", "detect grasps in an RGB-D image"),
    "scenes": ("perception.commands.scenes", "generate RGB-D scenes with ground truth"),
    "train": ("perception.commands.train", "train a saliency segmentation model"),
    "segment": ("perception.commands.segment", "run a segmentation model on an image"),
    "sod-eval": ("perception.commands.sod_eval", "evaluate saliency maps (MAE, F, E, S)"),
    "config-schema": ("sp_motion.commands.config_schema", "print the JSON Schema of a config file (editor completion)"),
}


# Everything float() reads that starts with "-" (-1, -.5, -1e-3, -inf, -nan): a value, not an
# option. argparse's own pattern (^-\d+$|^-\d*\.\d+$ in 3.11) misses exponents, inf and nan,
# so "--point 0.5 0.05 -inf" failed with "expected 3 arguments".
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


class UsageError(Exception):
    """A malformed command line (argparse's complaint, made one line by :func:`main`)."""


class _Parser(argparse.ArgumentParser):
    """argparse with negative numbers as values and errors raised (main prints one line)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER  # read by parse_args (CPython 3.8-3.13)

    def error(self, message: str):  # argparse prints usage + "prog: error: ..." and exits 2
        message = re.sub(r"^argument (\S+): ", r"\1: ", message)
        raise UsageError(f"{message} (see {self.prog} --help)")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = _Parser(prog="sp-motion", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if only == name:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .errors import SpMotionError

    argv = sys.argv[1:] if argv is None else list(argv)
    only = argv[0] if argv and argv[0] in COMMANDS else None
    try:
        parser = build_parser(only)
    except ModuleNotFoundError as exc:  # a subcommand whose module is not built yet
        print(f"error: command {only!r} is not available ({exc})", file=sys.stderr)
        return 2
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:  # one line, exit 2 (argparse's code for a bad command line)
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except SpMotionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except FileNotFoundError as exc:
        print(f"error: file not found: {exc.filename or exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # e.g. an output path that is a directory or not writable
        reason = exc.strerror or str(exc) or type(exc).__name__
        print(f"error: {exc.filename}: {reason}" if exc.filename else f"error: {reason}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
