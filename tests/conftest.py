"""Shared pytest configuration: the ``golden`` marker and a once-per-session compile warm-up.

The compiled code (numba, ``cache=True``) is compiled, or loaded from the on-disk cache, the
first time each entry point runs in a process. Without a warm-up that cost lands on whichever
test happens to run first (one lanes test took 111 s on a cold cache), and ``--durations``
blames it. So, after collection and before the first test, the session runs each compiled entry
point once, on short episodes (``--set mdp.run_time_s=0.5``: numba specialises on types, not
values), through the same public commands the tests use (the command line in process and the
registered vector env; no internal kernel is named, so it survives renames inside the package):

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

Worker processes forked by the tests inherit what the warm-up compiled. The warm-up prints one
line when it starts and one when it ends (with its time); it is skipped when only one test
module is collected (its time then shows on that module's tests, which is where it belongs) or
with ``MINERAIL_TEST_WARMUP=0``; ``MINERAIL_TEST_WARMUP=1`` forces it. A failure in the warm-up
is reported in one line and does not stop the session: the tests that use the broken entry point
fail on their own, with their own messages.

Threads: the session runs torch (and OpenMP/BLAS) on one thread (``OMP_NUM_THREADS=1`` unless
already set, inherited by the processes the tests start), as ``minerail train --algo`` and the
deep RL evaluation do themselves (``torch.set_num_threads(1)``). The tests that drive
Stable-Baselines3 directly would otherwise run torch's two-thread pool on networks too small to
split: on two cores shared with other work that cost about 7 s of CPU time in tests/test_sb3.py
and tests/test_env_sb3.py (21.5 s against 14.5 s), and no test reads a thread count.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
import time

# before any test module imports torch or NumPy (both read it when their thread pools start)
os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "golden: compares every preset's outputs with tests/golden/golden.json "
        "(runs by default; deselect with -m 'not golden')")


def _warm_up_steps():
    """(name, callable) of the warm-up, each through a public entry point."""
    from minerail.cli import main

    def cli(*argv):
        def run():
            rc = main(list(argv))
            if rc:
                raise RuntimeError(f"minerail {' '.join(argv)} exited {rc}")
        return run

    def vector_env():
        import gymnasium as gym
        import numpy as np

        import minerail  # noqa: F401  (registers the env)

        env = gym.make_vec("minerail/MineLoco-v0", num_envs=2)
        try:
            env.reset(seed=0)
            n = int(env.single_action_space.n)
            for a in range(3):
                env.step(np.full(2, min(n - 1, 400 + a), dtype=np.int64))
        finally:
            env.close()

    def lanes():
        # the lanes loop (batched physics) as reproduce and the lanes tests run it; reproduce
        # itself would also draw its report (seconds of matplotlib), hence its own function
        try:
            from minerail.config import load_config
            from minerail.experiments.train import train_group
        except ImportError:  # renamed by a refactor: the command line still reaches it
            return cli("reproduce", "--seeds", "2", "--episodes", "1", "--workers", "1",
                       "--lanes", "2", "--greedy-every", "0", "--out", "rp", "--quiet",
                       *short)()
        cfg = load_config("paper", [short[1]])
        train_group(cfg, [("ieg", 0, "lanes/a"), ("linear", 1, "lanes/b")], 1, quiet=True)

    def matrix():
        # the matrix cells (greedy Q-table loop, shield, PI, car following, minimum time), as
        # evaluate --matrix and the greedy checks run them, without the matrix's figures
        try:
            import numpy as np

            from minerail.config import load_config
            from minerail.experiments.cells import run_cell

            cfg = load_config("paper", [short[1]])
            q = np.load("tf/q_table.npz", allow_pickle=False)["q"]
            for controller in ("q_ieg", "q_ieg+shield", "pi", "car_following",
                               "min_time_tracking", "min_time_open_loop"):
                run_cell(cfg, controller, 0.4, "sudden", 1, 0, 1.0, qtable=q)
        except (ImportError, AttributeError, TypeError, KeyError):  # renamed by a refactor
            cli("evaluate", "--matrix", "--controllers", "q_ieg,q_ieg+shield,pi,car_following,"
                "min_time_tracking,min_time_open_loop", "--mu0-list", "0.4", "--families",
                "sudden", "--scenarios", "1", "--jobs", "1", "--qtable-ieg", "tf/q_table.npz",
                "--out", "mx", "--quiet", *short)()

    # a short episode compiles the same code as a long one (numba specialises on types)
    short = ("--set", "mdp.run_time_s=0.5")
    return [
        ("simulate", cli("simulate", "--duration", "0.2", "--torque", "200", "--brake", "10",
                         "--out", "sim.parquet", "--json", "--quiet")),
        ("simulate --speed-hold", cli("simulate", "--track", "straight", "--duration", "0.2",
                                      "--torque", "388", "--mu0", "0.2", "--speed-hold",
                                      "--json", "--quiet")),
        ("train fused", cli("train", "--path", "fused", "--episodes", "1", "--out", "tf",
                            "--json", "--quiet", *short)),
        ("train gym --shield", cli("train", "--path", "gym", "--shield", "--episodes", "1",
                                   "--out", "tg", "--json", "--quiet", *short)),
        ("evaluate", cli("evaluate", "--qtable", "tf/q_table.npz", "--episodes", "1",
                         "--json", "--quiet", *short)),
        ("lanes", lanes),
        ("evaluate --matrix", matrix),
        ("braking-distance", cli("braking-distance", "--speed", "2.83", "--json", "--quiet")),
        ("vector env", vector_env),
    ]


def _wants_warm_up(session) -> bool:
    forced = os.environ.get("MINERAIL_TEST_WARMUP")
    if forced is not None:
        return forced not in ("0", "", "no", "false")
    if session.config.option.collectonly or not session.items:
        return False
    return len({item.path for item in session.items}) > 1


def pytest_collection_finish(session):
    if not _wants_warm_up(session):
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")

    def say(text):
        if reporter is not None:
            reporter.write_line(text)

    say("minerail: compiling the compiled entry points once for this session (simulate, "
        "fused/gym/shielded training, lanes, baselines, vector env) ...")
    t0 = time.perf_counter()
    failed, spent = [], []
    prev = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="minerail-warmup-") as tmp:
        os.chdir(tmp)
        try:
            for name, step in _warm_up_steps():
                sink = io.StringIO()
                t1 = time.perf_counter()
                try:
                    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
                        step()
                except Exception as exc:  # reported in one line; the tests show the cause
                    failed.append(f"{name} ({type(exc).__name__}: {str(exc)[:120]})")
                spent.append(f"{name} {time.perf_counter() - t1:.1f}")
        finally:
            os.chdir(prev)
    done = f"minerail: warm-up done in {time.perf_counter() - t0:.1f} s ({', '.join(spent)})"
    say(done if not failed else f"{done}; failed (the tests will show why): {'; '.join(failed)}")
