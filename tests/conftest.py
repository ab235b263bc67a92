"""Shared pytest configuration: the ``golden`` marker and a once-per-session compile warm-up.

The compiled code (numba, ``cache=True``) is compiled, or loaded from the on-disk cache, the
first time each entry point runs in a process. Without a warm-up that cost lands on whichever
test happens to run first (one lanes test took 111 s on a cold cache), and ``--durations``
blames it. So, after collection and before the first test, the session runs each compiled entry
point once, on short episodes (``--set mdp.run_time_s=0.5``: numba specialises on types, not
values), through the same public commands the tests use (the command line in process and the
registered vector env; no internal kernel is named, so it survives renames inside the package).
The steps stand in tests/warmup.py, in two groups that compile disjoint kernels, and run in two
processes side by side (about half the serial time on two cores); this process, xdist's workers
and the processes tests start then load the machine code from numba's on-disk cache:

- ``minerail simulate`` (the physics, single vehicle; with a trace, and with the speed hold);
- ``minerail train --path fused`` (the task step inside the fused episode loop);
- ``minerail train --path gym --shield`` (the env's step and the shield);
- ``minerail evaluate`` (the fused greedy evaluation);
- ``minerail.experiments.train.train_group`` with 2 lanes, the function ``minerail reproduce``
  runs (the lanes loop and the batched physics; falls back to ``minerail reproduce`` if renamed);
- ``minerail.experiments.cells.run_cell``, the cells of ``minerail evaluate --matrix`` (the
  greedy loop, the shield, the baselines, the minimum-time controllers; falls back to
  ``minerail evaluate --matrix`` on a tiny grid if renamed);
- ``minerail braking-distance``;
- ``gymnasium.make_vec("minerail/MineLoco-v0")`` reset and steps (the vector env).

With xdist (``-n``, as the project's pytest settings run it) the warm-up runs in the controlling
process before the workers start. It prints one line when it starts and one when it ends (with
each step's time); it is skipped when only one test module runs (its time then shows on that
module's tests, which is where it belongs) or with ``MINERAIL_TEST_WARMUP=0``;
``MINERAIL_TEST_WARMUP=1`` forces it. A failure in the warm-up is reported in one line and does
not stop the session: the tests that use the broken entry point fail on their own, with their
own messages.

Threads: the session runs torch (and OpenMP/BLAS) on one thread (``OMP_NUM_THREADS=1`` unless
already set, inherited by the processes the tests start), as ``minerail train --algo`` and the
deep RL evaluation do themselves (``torch.set_num_threads(1)``). The tests that drive
Stable-Baselines3 directly would otherwise run torch's two-thread pool on networks too small to
split: on two cores shared with other work that cost about 7 s of CPU time in tests/test_sb3.py
and tests/test_env_sb3.py (21.5 s against 14.5 s), and no test reads a thread count.
"""

from __future__ import annotations

import os
import tempfile
import time

import pytest

# before any test module imports torch or NumPy (both read it when their thread pools start)
os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "golden: compares every preset's outputs with tests/golden/golden.json "
        "(runs by default; deselect with -m 'not golden')")


def _wants_warm_up(config, items=None) -> bool:
    """Warm up unless told not to, or unless one test module runs (its compile time then shows
    on its own tests): by the collected ``items``, or before collection by the arguments."""
    forced = os.environ.get("MINERAIL_TEST_WARMUP")
    if forced is not None:
        return forced not in ("0", "", "no", "false")
    if config.option.collectonly:
        return False
    if items is not None:
        return len({item.path for item in items}) > 1
    paths = {a.split("::")[0] for a in config.args}
    return len(paths) > 1 or any(os.path.isdir(p) for p in paths)


def _warm_up(config) -> None:
    """The warm-up's groups (tests/warmup.py), one process each, side by side; every later
    process of the session (this one, xdist's workers, the processes tests start) loads the
    compiled code from numba's on-disk cache. Reports one line when it starts and one when it
    ends."""
    import json
    import subprocess
    import sys

    from warmup import GROUPS

    import minerail  # noqa: F401  (checks the on-disk cache against the source once, here)

    reporter = config.pluginmanager.get_plugin("terminalreporter")

    def say(text):
        if reporter is not None:
            reporter.write_line(text)

    say(f"minerail: compiling the compiled entry points once for this session in "
        f"{len(GROUPS)} processes (simulate, fused/gym/shielded training, lanes, baselines, "
        "vector env) ...")
    script = os.path.join(os.path.dirname(__file__), "warmup.py")
    t0 = time.perf_counter()
    spent, failed = [], []
    with tempfile.TemporaryDirectory(prefix="minerail-warmup-") as tmp:
        procs = []
        for g in range(len(GROUPS)):
            cwd = os.path.join(tmp, str(g))
            os.mkdir(cwd)
            procs.append(subprocess.Popen([sys.executable, script, str(g)], cwd=cwd,
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                          text=True))
        for g, proc in enumerate(procs):
            out, err = proc.communicate()
            try:
                result = json.loads(out.strip().splitlines()[-1])
            except (IndexError, ValueError):
                failed.append(f"group {g} (exit {proc.returncode}: "
                              f"{(err.strip().splitlines() or ['no output'])[-1][:160]})")
                continue
            spent += [f"{name} {sec:.1f}" for name, sec in result["spent"].items()]
            failed += result["failed"]
    done = f"minerail: warm-up done in {time.perf_counter() - t0:.1f} s ({', '.join(spent)})"
    say(done if not failed else f"{done}; failed (the tests will show why): {'; '.join(failed)}")


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session):
    # with xdist (-n), before its workers start: they then only load the compiled code
    config = session.config
    if getattr(config.option, "numprocesses", None) and not hasattr(config, "workerinput") \
            and _wants_warm_up(config):
        _warm_up(config)
        os.environ["MINERAIL_TEST_WARMED"] = "1"  # the workers inherit it


def pytest_collection_finish(session):
    if os.environ.get("MINERAIL_TEST_WARMED") == "1" or not session.items \
            or not _wants_warm_up(session.config, session.items):
        return
    _warm_up(session.config)
    os.environ["MINERAIL_TEST_WARMED"] = "1"
