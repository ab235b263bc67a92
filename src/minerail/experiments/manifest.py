"""What a run manifest records of the machine: package versions, the git commit, the command
line (the files themselves are written by :mod:`minerail.io`)."""

from __future__ import annotations

import functools
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

PACKAGES = ("minerail", "numpy", "numba", "gymnasium", "pandas", "pyarrow", "matplotlib",
            "ray", "fmpy", "stable-baselines3", "torch")


def package_versions() -> dict[str, str | None]:
    return dict(_package_versions())


@functools.cache
def _package_versions() -> dict[str, str | None]:  # once per process: runs write many records
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


@functools.cache
def git_commit() -> str | None:
    """The commit of the source tree minerail runs from, if it is a git checkout (looked up
    once per process)."""
    here = Path(__file__).resolve().parent
    try:
        res = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        if res.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=5).stdout.strip()
        return res.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def command_line() -> str:
    return " ".join(sys.argv)
