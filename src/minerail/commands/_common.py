"""Options and helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from minerail.errors import ConfigError


def add_config_options(parser: argparse.ArgumentParser, default: str = "paper") -> None:
    parser.add_argument("--config", default=default, metavar="FILE|PRESET",
                        help=f"scenario preset name or TOML file (default: {default})")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE",
                        help="override one config value, e.g. --set adhesion.mu0=0.2 "
                        "(repeatable)")


def defaults_of(options: type) -> dict[str, Any]:
    """The field defaults of an options dataclass: a command's flags take their defaults from
    it, so each default is written once."""
    return {f.name: f.default for f in dataclasses.fields(options)
            if f.default is not dataclasses.MISSING}


def add_quiet(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def subparser(sub, name: str, help_text: str, examples: str) -> argparse.ArgumentParser:
    return sub.add_parser(name, help=help_text, description=help_text,
                          epilog="examples:\n" + examples,
                          formatter_class=argparse.RawDescriptionHelpFormatter)


def help_and_usage_error(parser: argparse.ArgumentParser) -> int:
    """A command group run without its subcommand: its help, and exit status 2."""
    parser.print_help()
    return 2


#: positional and renamed arguments, for messages
_NAMES = {"overrides": "--set", "run": "RUN", "run_a": "RUN_A", "run_b": "RUN_B",
          "file": "FILE", "grid": "--grid"}
#: arguments that name a file or folder: an empty value is refused
_PATHS = ("out", "plot", "xlsx", "file", "run", "run_a", "run_b", "config", "track", "qtable",
          "torque_csv", "sb3", "preset")
#: the largest whole number any flag takes (seeds are 64-bit)
MAX_INT = 2**63 - 1
#: episodes per run and runs per job: beyond these the per-episode records do not fit in memory
MAX_EPISODES = 10_000_000
MAX_RUNS = 100_000


def flag_name(dest: str) -> str:
    return _NAMES.get(dest, "--" + dest.replace("_", "-"))


def check_text(where: str, text: str) -> str:
    """A command-line string without line breaks or other control characters."""
    bad = [c for c in text if ord(c) < 32 or ord(c) == 127]
    if bad:
        raise ConfigError(f"{where} = {text!r} contains a control character ({bad[0]!r}); "
                          "one line of printable text is allowed.")
    return text


def check_arguments(args: argparse.Namespace) -> None:
    """Checks every command's parsed arguments get before it runs: numbers finite and within
    64 bits, strings on one line, file and folder names not empty."""
    for dest, value in vars(args).items():
        if dest == "func" or value is None:
            continue
        name = flag_name(dest)
        values = value if isinstance(value, list) else [value]
        for v in values:
            if isinstance(v, bool):
                continue
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f"{name} = {v!r} must be a finite number.")
            if isinstance(v, int) and abs(v) > MAX_INT:
                raise ConfigError(f"{name} = {v} is too large; allowed |value| <= 2**63 - 1.")
            if isinstance(v, str):
                check_text(name, v)
                if dest in _PATHS and not v.strip():
                    raise ConfigError(f"{name} must not be empty; give a file or folder name.")


def check_count(name: str, value: int | None, lo: int, hi: int) -> int | None:
    """A whole-number flag within ``[lo, hi]`` (``None`` passes: the default applies)."""
    if value is not None and not lo <= value <= hi:
        raise ConfigError(f"{name} = {value} is out of range; allowed [{lo}, {hi:,}].")
    return value


def check_training_grid(args: argparse.Namespace, min_seeds: int) -> None:
    """The output folder and the sizes of a job of many training runs (reproduce, sweep)."""
    check_out_dir(args.out)
    check_count("--seeds", args.seeds, min_seeds, MAX_RUNS)
    check_count("--first-seed", args.first_seed, 0, MAX_INT - args.seeds)
    check_count("--episodes", args.episodes, 1, MAX_EPISODES)
    check_count("--workers", args.workers, 1, 1024)
    check_count("--lanes", args.lanes, 0, MAX_RUNS)


def _probe_writable(folder: Path, name: str) -> None:
    """Create and remove a file in the nearest existing ancestor of ``folder``."""
    probe = folder
    while not probe.exists():
        if probe.is_symlink():
            raise ConfigError(f"{name}: {str(probe)!r} is a dangling link; give a real folder.")
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigError(f"{name}: {str(probe)!r} is a file, so no folder can be made in it.")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".minerail-probe-", dir=probe)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise ConfigError(f"{name}: cannot write in {str(probe)!r} ({exc.strerror or exc}); "
                          "choose a writable folder.") from None


def shown(text: str, limit: int = 60) -> str:
    """``text`` quoted for a message, cut to about ``limit`` characters."""
    text = str(text)
    return repr(text) if len(text) <= limit else repr(text[:limit - 20] + "..." + text[-17:])


def _check_name_lengths(name: str, text: str) -> None:
    """Each component of the path within the file system's name limit (NAME_MAX, PATH_MAX)."""
    name_max, path_max = 255, 4096
    with contextlib.suppress(OSError, ValueError, AttributeError):
        probe = Path(text).parent
        while not probe.exists():
            probe = probe.parent
        name_max = os.pathconf(probe, "PC_NAME_MAX")
        path_max = os.pathconf(probe, "PC_PATH_MAX")
    if len(os.fsencode(text)) >= path_max:
        raise ConfigError(f"{name} {shown(text)} is {len(os.fsencode(text))} bytes long; "
                          f"allowed fewer than {path_max}.")
    for part in Path(text).parts:
        if len(os.fsencode(part)) > name_max:
            raise ConfigError(f"{name} {shown(text)}: the name {shown(part, 40)} is "
                              f"{len(os.fsencode(part))} bytes long; allowed at most "
                              f"{name_max}.")


def check_out_dir(path: str | Path, name: str = "--out") -> Path:
    """The output folder rule every command shares: a real folder (not a symbolic link, not a
    file) that exists or can be created, and can be written. Commands write and clear only
    their own files in it (:func:`minerail.io.check_folder`, :mod:`minerail.experiments.runio`)."""
    from minerail.io import check_folder

    text = str(path)
    if not text.strip():
        raise ConfigError(f"{name} must not be empty; give a folder name.")
    check_text(name, text)
    _check_name_lengths(name, text)
    out = Path(text)
    if out.is_symlink():
        check_folder(out, f"{name}")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{name} {shown(text)} exists and is not a directory.")
    _probe_writable(out, f"{name} {shown(text)}")
    return out


def check_out_file(path: str | Path, name: str, suffixes: tuple[str, ...] = ()) -> Path:
    """An output file whose folder exists or can be created and can be written; not a
    symbolic link (a file is written beside it and renamed over it,
    :func:`minerail.io.atomic_write`, so a link would be replaced, not followed: refused)."""
    text = str(path)
    if not text.strip():
        raise ConfigError(f"{name} must not be empty; give a file name.")
    check_text(name, text)
    _check_name_lengths(name, text)
    out = Path(text)
    if suffixes and out.suffix.lower() not in suffixes:
        raise ConfigError(f"{name} {shown(text)} must end in {' or '.join(suffixes)}.")
    if out.is_symlink():
        raise ConfigError(f"{name} {shown(text)} is a symbolic link; minerail does not write "
                          "through links. Remove the link or give another file name.")
    if out.is_dir() or text.endswith(("/", os.sep)):
        raise ConfigError(f"{name} {shown(text)} is a folder; give a file name.")
    if out.exists() and not out.is_file():
        raise ConfigError(f"{name} {shown(text)} exists and is not a regular file.")
    _probe_writable(out.parent, f"{name} {shown(text)}")
    return out
