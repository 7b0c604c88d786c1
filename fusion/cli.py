"""``python -m fusion COMMAND ...``: the engine's command line for pipelines.

Each command lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``. Bad input prints one line on stderr and exits with status 2; a bug
prints one "internal error, please report" line and exits with status 1.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from .errors import TakeError, Cancelled

COMMANDS = {
    "inspect": ("cli_inspect", "summarise a take (take.json, NTU .skeleton, Azure JSON)"),
    "simulate": ("sim.cli", "simulate a multi-Kinect take with ground truth"),
    "evaluate": ("evaluate", "grade a fused.csv against ground truth"),
    "fuse": ("cli_fuse", "fuse a take's skeletons into fused.csv"),
}


def one_line(text: str) -> str:
    """A message as exactly one line: a file name or a value from a hostile file may hold
    line breaks (a camera named "cam1\\n"), shown escaped instead."""
    return text.replace("\\", "\\\\").replace("\r", "\\r").replace("\n", "\\n") \
        if ("\n" in text or "\r" in text) else text


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m fusion", description=(
        "Skeleton Fusion engine: inspect, simulate, fuse and evaluate multi-Kinect takes."))
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    runners = {}
    for name, (mod, help_) in COMMANDS.items():
        m = importlib.import_module(f".{mod}", __package__)
        sp = sub.add_parser(name, help=help_, description=help_)
        m.add_arguments(sp)
        runners[name] = m.run
    args = p.parse_args(argv)
    if not args.command:
        p.print_help(sys.stderr)
        return 2
    try:
        return int(runners[args.command](args) or 0)
    except TakeError as e:
        print(f"error: {one_line(str(e))}", file=sys.stderr)
        return 2
    except Cancelled:
        print("cancelled", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        # A bug, not bad input: one line and exit 1 (bad input is 2), the traceback only
        # on request, so a pipeline's log stays readable. FUSION_DEBUG=1 re-raises (tests
        # and the fuzz harness see the real traceback; nothing is masked there).
        if os.environ.get("FUSION_DEBUG"):
            raise
        msg = " ".join(str(e).split())[:300]
        print(f"internal error, please report: {type(e).__name__}: {msg} (run with "
              f"FUSION_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1
