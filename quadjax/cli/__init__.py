"""Command line.

``quadjax reproduce --out DIR`` runs chapter 5 and writes metrics, claims, figures and the
trajectories they plot (``trajectories.npz``: reload with ``quadjax.load_trajectories``);
``quadjax sweep CONFIG.toml --out DIR`` runs a resumable sweep / Monte-Carlo into a netCDF dataset;
``quadjax plot DIR`` draws a finished sweep; ``quadjax tune CONFIG.toml --out DIR`` tunes weights by
gradient; ``quadjax sensitivity NAME`` prints d metric / d parameter; ``quadjax list`` shows the
scenarios, overrides, metrics and prediction models.

A directory a command writes holds one run (``run.json``; ``quadjax.rundir``): another run into it
is refused unless ``--force``, which deletes what it replaces. A bad argument is one line,
``quadjax <command>: error: ...``, exit status 2, before anything is written or compiled.
"""

# one module per command, each with add_parser(sub) and run(args) (``listing`` is ``list``), and
# ``common``, what they share

from __future__ import annotations

import argparse
import os
import sys

from .. import rundir
from ..version import __version__
from . import (
    common,
    compare,
    fleet,
    fly,
    kernels,
    listing,
    plot,
    realtime,
    reproduce,
    sensitivity,
    sweep,
    tune,
)
from .reproduce import PERTURBATION_PRESETS, REPRODUCE_PERTURBATIONS  # noqa: F401
from .reproduce_extras import TOUCHDOWN_EXTRA  # noqa: F401

__all__ = ["main", "COMMANDS", "common", "PERTURBATION_PRESETS", "REPRODUCE_PERTURBATIONS", "TOUCHDOWN_EXTRA"]

#: the commands in the order ``quadjax --help`` lists them: ``{name: module}``
COMMANDS = dict(
    reproduce=reproduce,
    sweep=sweep,
    plot=plot,
    tune=tune,
    sensitivity=sensitivity,
    fly=fly,
    fleet=fleet,
    realtime=realtime,
    kernels=kernels,
    list=listing,
    compare=compare,
)


def _parser():
    parser = argparse.ArgumentParser(prog="quadjax", description=__doc__)
    parser.add_argument("--version", action="version", version=f"quadjax {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for module in COMMANDS.values():
        module.add_parser(sub)
    return parser


def main(argv=None) -> int:
    """Run a command; returns its exit status. A bad argument or config is one line on stderr,
    ``quadjax <command>: error: ...``, and status 2 (as argparse's own errors), never a traceback
    (``QUADJAX_TRACEBACK=1`` shows it). Nothing is written or compiled before every input passed."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, argparse's usage errors
        return e.code if isinstance(e.code, int) else 0 if e.code is None else 2
    before = rundir.held()
    try:
        try:
            common.check_args(args)  # every declared flag by its rule, before anything starts
            return COMMANDS[args.command].run(args)
        finally:
            rundir.release_all(keep=before)  # what the command wrote is recorded in run.json
    except KeyboardInterrupt:  # Ctrl-C: what was written stays, and a rerun resumes from it
        if os.environ.get("QUADJAX_TRACEBACK") == "1":
            raise
        where = getattr(args, "out", None)
        print(f"quadjax {args.command}: interrupted"
              + (f"; what was written to {where} is kept: rerun the same command to go on"
                 if where else ""), file=sys.stderr)
        return 130
    except (ValueError, TypeError) as e:
        if os.environ.get("QUADJAX_TRACEBACK") == "1":
            raise
        message = " ".join(str(e).split())
        print(f"quadjax {args.command}: error: {message}", file=sys.stderr)
        return 2
    except RuntimeError as e:  # a run that failed (a side of a real-time run, a kernel's build)
        if os.environ.get("QUADJAX_TRACEBACK") == "1":
            raise
        message = " ".join(str(e).split())
        print(f"quadjax {args.command}: error: {message}", file=sys.stderr)
        return 1
    except OSError as e:  # the machine's: a full disk, a file that vanished (what was written stays)
        if os.environ.get("QUADJAX_TRACEBACK") == "1":
            raise
        print(f"quadjax {args.command}: error: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
