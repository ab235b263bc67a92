"""The ``minerail`` command line: parses and dispatches; each subcommand lives in its own module
under :mod:`minerail.commands` (listed in :func:`command_modules`) and imports its heavy parts
lazily.

One error path for every command (:func:`main`): a failure the user caused (a config value, a
number, a path, a damaged record, a missing extra) is one line naming the field or file and what
is allowed, exit status 2; a failure during the work (the disk filled up, the simulator failed)
is one line, exit status 1; a closed stdout (``minerail simulate --json | head -1``) ends
quietly. A traceback is printed only with ``MINERAIL_DEBUG=1``.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
from typing import NoReturn

from minerail.errors import ConfigError, SimulationError

EPILOG = """examples:
  minerail reproduce                         the paper's evaluation, 10 seeds x 500 episodes
  minerail simulate --torque 200 --json      open-loop run on the paper's route
  minerail torque-study --out runs/torque    the paper's torque study (section II.D)
  minerail train --schedule ieg --seed 0 --out runs/ieg0
  minerail config show --preset paper
run 'minerail COMMAND --help' for a command's options and examples."""

#: the optional extras (pyproject ``[project.optional-dependencies]``) by top-level module
EXTRAS = {"torch": "deep", "stable_baselines3": "deep", "ray": "ray", "fmpy": "fmu",
          "pythonfmu": "fmu", "pythonfmu3": "fmu", "openpyxl": "excel", "hypothesis": "test"}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2, no usage dump
        sys.stderr.write(f"minerail: error: {message}\n")
        raise SystemExit(2)


def command_modules() -> tuple:
    """The modules of the subcommands, in name order (the order of ``minerail --help``): plain
    imports, so that the import graph (import-linter) sees them; a new command module is added
    here (tests/test_cli_errors.py checks that none is left out)."""
    from minerail.commands import (
        animate,
        braking_distance,
        compare,
        config,
        evaluate,
        export,
        fmu,
        report,
        reproduce,
        sensitivity,
        simulate,
        sweep,
        torque_study,
        train,
    )

    return (animate, braking_distance, compare, config, evaluate, export, fmu, report,
            reproduce, sensitivity, simulate, sweep, torque_study, train)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="minerail",
        description="Simulator, Gymnasium environment and RL toolkit for the CTY1.5/6 mining "
        "electric locomotive.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    from minerail import __version__

    parser.add_argument("--version", action="version", version=f"minerail {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for module in command_modules():
        module.register(sub)
    return parser


def _fail(message: str, code: int) -> int:
    text = " ".join(str(message).split())  # one line, whatever the exception carried
    sys.stderr.write(f"minerail: error: {text}\n")
    return code


def _os_error_text(exc: OSError) -> str:
    where = f" {exc.filename!r}" if exc.filename else ""
    reason = exc.strerror or str(exc)
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        at = f" writing{where}" if where else ""
        return (f"no space left on the device{at}; files already written are intact "
                "(writes are atomic): free some space and rerun (with --resume for train and "
                "reproduce).")
    if exc.errno == errno.EMFILE:
        return f"too many open files{where} ({reason}); raise 'ulimit -n' and rerun."
    return f"cannot use{where or ' a file'}: {reason}."


def _dispatch(args: argparse.Namespace) -> int:
    from minerail.commands._common import check_arguments

    check_arguments(args)
    if not getattr(args, "quiet", False):
        from minerail._jitcache import announce_compiling

        announce_compiling()  # a cold numba cache is not a hang (a terminal only)
    return int(args.func(args) or 0)


def main(argv: list[str] | None = None) -> int:
    debug = bool(os.environ.get("MINERAIL_DEBUG"))
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        try:
            return _dispatch(args)
        except BrokenPipeError:
            raise
        except ConfigError as exc:
            return _fail(str(exc), 2)
        except SimulationError as exc:
            return _fail(f"the simulation failed: {exc}", 1)
        except KeyboardInterrupt:
            sys.stderr.write("minerail: interrupted; saved work is intact (use --resume).\n")
            return 130
        except ImportError as exc:
            if debug:
                raise
            name = (getattr(exc, "name", None) or "").split(".")[0]
            extra = EXTRAS.get(name)
            if extra is None:
                return _fail(f"a module could not be imported ({exc}); reinstall minerail.", 1)
            return _fail(f"this needs the optional package {name!r}: pip install "
                         f"'minerail[{extra}]'.", 2)
        except MemoryError:
            return _fail("out of memory: the requested sizes (episodes, seeds, grid, trace) "
                         "do not fit; choose smaller ones.", 2)
        except OSError as exc:
            if debug:
                raise
            return _fail(_os_error_text(exc), 1)
        except RecursionError:
            return _fail("the input is nested too deeply.", 2)
        except Exception as exc:  # a bug: still one line, the traceback on request
            if debug:
                raise
            return _fail(f"internal error ({type(exc).__name__}: {exc}); rerun with "
                         "MINERAIL_DEBUG=1 for the traceback and report it.", 1)
    except BrokenPipeError:
        # the reader went away (e.g. '| head -1'): stop quietly, no flush error at exit
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
