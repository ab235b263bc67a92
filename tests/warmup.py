"""The test session's compile warm-up (run by tests/conftest.py; see its docstring).

Each step runs one compiled entry point once through a public command. The steps fall in
``GROUPS`` that compile disjoint kernels, so that the session runs them in parallel, one
process per group, and the tests then load the machine code from numba's on-disk cache:
``python tests/warmup.py GROUP`` runs one group in the current directory and prints one JSON
line, {"spent": {step: seconds}, "failed": [step (error), ...]}.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import time

# two groups of about equal compile time on a cold cache (the lanes kernel alone is the
# largest: 74 to 91 s of a 211 to 255 s serial warm-up in CI)
GROUPS = (
    ("lanes", "vector env", "braking-distance"),
    ("simulate", "simulate --speed-hold", "train fused", "train gym --shield", "evaluate",
     "evaluate --matrix"),
)


def steps():
    """(name, callable) of the warm-up, each through a public entry point, in an order where a
    step finds what an earlier one of its group wrote (``evaluate`` reads ``train fused``'s
    table)."""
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



def run(names) -> dict:
    """Run the steps ``names`` (in ``steps()``'s order) in the current directory; a failure is
    recorded in one line and the next step runs (the tests then show the cause)."""
    spent, failed = {}, []
    for name, step in steps():
        if name not in names:
            continue
        sink = io.StringIO()
        t0 = time.perf_counter()
        try:
            with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
                step()
        except Exception as exc:  # noqa: BLE001  (reported; the tests show the cause)
            failed.append(f"{name} ({type(exc).__name__}: {str(exc)[:120]})")
        spent[name] = round(time.perf_counter() - t0, 1)
    return {"spent": spent, "failed": failed}


if __name__ == "__main__":
    print(json.dumps(run(GROUPS[int(sys.argv[1])])))
