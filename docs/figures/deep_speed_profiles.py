"""Draw docs/figures/deep_speed_profiles.png: speed against position of the PI baseline and of
greedy deep RL policies on one sudden-obstacle scenario of ``paper`` (mu0 0.4).

Usage (run folders of ``minerail train --algo ...``, each as LABEL=DIR)::

    python docs/figures/deep_speed_profiles.py OUT.png SEED "PPO seed 2=runs/ppo-2" ...

The figure in docs/learning.md section 10 ("Trip time") is
``OUT.png 7 "PPO L' seed 2=runs/ppo-2" "PPO time term 2.0 (S) seed 2=runs/ppo-time2-2"
"PPO every family (R) seed 0=runs/ppo-dmix-0" "DQN seed 1=runs/dqn-1"``.
"""

import sys

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import minerail.envs as me  # noqa: E402
from minerail.agents.sb3 import load_agent  # noqa: E402
from minerail.config import load_config  # noqa: E402
from minerail.control.baselines import command_of, make_controller  # noqa: E402
from minerail.control.sim import Command  # noqa: E402
from minerail.experiments.deep import greedy_lanes  # noqa: E402


def pi_trace(cfg, seed):
    env = me.make(cfg, observation="continuous", action="continuous")
    base = env.unwrapped
    pol = make_controller("pi", cfg)
    obs, info = env.reset(seed=seed)
    pol.reset(info)
    xs, vs = [], []
    while True:
        tq, br = command_of(pol.act(obs, info))
        tq = min(max(tq, base.torque_min_nm), base.torque_max_nm)
        obs, _, te, tr, info = env.step(Command(base.action_of(tq), max(br, 0.0)))
        xs.append(info["position_m"])
        vs.append(info["speed_mps"])
        if te or tr:
            return np.array(xs), np.array(vs), info["time_s"]


def policy_trace(cfg, seed, run):
    model, manifest = load_agent(run)
    venv, act = greedy_lanes(model, manifest, cfg, 1)
    obs, _ = venv.reset(seed=seed)
    xs, vs, steps = [], [], 0
    while True:
        obs, _, te, tr, _ = venv.step(act(obs))
        steps += manifest["action_repeat"]
        xs.append(float(venv.locos[0, 1]))
        vs.append(float(venv.locos[0, 2]))
        if te[0] or tr[0]:
            return np.array(xs), np.array(vs), steps * cfg.integrator.dt_control_s


def main(argv):
    out, seed, runs = argv[0], int(argv[1]), argv[2:]
    cfg = load_config("paper")
    fig, ax = plt.subplots(figsize=(11, 4.2))
    x0 = 0.0
    for s in cfg.track.sections:
        ax.plot([x0, x0 + s.length_m], [s.speed_limit_mps] * 2, "k--", lw=1)
        x0 += s.length_m
    ax.plot([], [], "k--", lw=1, label="speed limit")
    x, v, t = pi_trace(cfg, seed)
    ax.plot(x, v, lw=2, label=f"PI ({t:.1f} s)")
    for run in runs:
        name, path = run.split("=", 1)
        x, v, t = policy_trace(cfg, seed, path)
        ax.plot(x, v, lw=1.4, label=f"{name} ({t:.1f} s)")
    dest = cfg.mdp.destination(cfg.track)
    tol = cfg.mdp.dest_tolerance_m
    ax.axvspan(dest - tol, dest + tol, color="green", alpha=0.15, label="arrival zone")
    ax.set_xlabel("position (m)")
    ax.set_ylabel("speed (m/s)")
    ax.set_xlim(0, x0 + 2)
    ax.set_ylim(0, 3.2)
    ax.set_title("greedy speed against position, one sudden-obstacle scenario at mu0 0.4 "
                 f"(seed {seed})")
    ax.legend(loc="lower center", ncol=3, fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print("wrote", out)


if __name__ == "__main__":
    main(sys.argv[1:])
