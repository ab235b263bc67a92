"""Print the return of scripted drivers on ``paper`` as a discounting learner sees it from the
start: sum_t gamma^k r_t, k the index of the agent's decision (``action_repeat`` control steps
of 10 ms each, 20 for the deep agents) that step t belongs to, for gamma 1 (the return itself)
and the discounts a deep agent could use. docs/learning.md section 10 ("The target speed in
the agent's view") uses it to ask whether the deep agents' discount (0.995 per 0.2 s decision)
still orders the PI's margins as the return does.

Usage::

    python docs/figures/discounted_returns.py [DRIVER,DRIVER,...] [SEEDS]

DRIVER: names of :mod:`minerail.control.scripted` (default: the PI at margins 0.01 to 0.30,
0.7 of the limits, half the limits); SEEDS: episodes per driver (default 4), each a
sudden-obstacle scenario at mu0 0.4, the scenario of ``reset(seed=s)``.
"""

import sys

import numpy as np

from minerail.agents.sb3 import default_action_repeat
from minerail.config import load_config
from minerail.control.baselines import command_of
from minerail.control.scripted import make_scripted
from minerail.control.sim import Command
from minerail.envs import make

DRIVERS = ("pi_m0.01", "pi_m0.05", "pi_m0.10", "pi_m0.15", "pi_m0.30", "limits_0.7",
           "limits_0.5")
GAMMAS = (1.0, 0.999, 0.995, 0.99)


def rewards(env, policy, seed: int) -> tuple[np.ndarray, dict]:
    """The per-step rewards of one sudden-obstacle episode and its last info."""
    base = env.unwrapped
    obs, info = env.reset(seed=seed, options={"scenario": "sudden"})
    policy.reset(info)
    out = []
    while True:
        torque, brake = command_of(policy.act(obs, info))
        torque = min(max(torque, base.grid.min_nm), base.grid.max_nm)
        obs, r, terminated, truncated, info = env.step(Command(base.action_of(torque),
                                                               max(brake, 0.0)))
        out.append(r)
        if terminated or truncated:
            return np.array(out), info


def main(argv: list[str]) -> None:
    names = argv[0].split(",") if argv else DRIVERS
    seeds = range(int(argv[1]) if len(argv) > 1 else 4)
    cfg = load_config("paper")
    env = make(cfg, observation="continuous", action="continuous", mu0=0.4)
    repeat = default_action_repeat("ppo")
    print("| driver | " + " | ".join(f"gamma {g:g}" for g in GAMMAS)
          + " | trip s | arrival % |")
    print("|---" * (len(GAMMAS) + 3) + "|")
    for name in names:
        policy = make_scripted(name, cfg, 0.4)
        if hasattr(policy, "bind"):
            policy.bind(env)
        rows = []
        for s in seeds:
            r, info = rewards(env, policy, s)
            k = np.arange(len(r)) // repeat
            rows.append([float((r * g ** k).sum()) for g in GAMMAS]
                        + [info["time_s"], info["end_reason"] == "destination"])
        a = np.array(rows, dtype=float)
        cells = " | ".join(f"{a[:, i].mean():.1f}" for i in range(len(GAMMAS)))
        print(f"| {name} | {cells} | {a[:, -2].mean():.1f} | {100 * a[:, -1].mean():.0f} |")
    env.close()


if __name__ == "__main__":
    main(sys.argv[1:])
