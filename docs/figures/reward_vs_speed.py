"""Draw docs/figures/reward_vs_speed.png and print its table: what a reward pays for driving
faster, with and without a learner's exploration noise.

The PI baseline is run with its target speed a band of 0.01 to 0.25 m/s below each limit (its
default is 0.05) on the same sudden-obstacle scenarios of ``paper`` (mu0 0.4, continuous
action), and each band's mean return is plotted against its mean trip time / T_min, once per
reward (the task's, and each ``--reward`` variant: ``--set`` overrides joined by ``;``) and
once per torque noise (``--noise``, N m: a Gaussian draw added to the PI's torque and held for
0.2 s, PPO's decision interval; PPO's default initial log std -1.5 is 0.22 x 300 N m = 66 N m).

Usage::

    python docs/figures/reward_vs_speed.py OUT.png [--seeds N] [--noise STD ...]
                                           [--reward "reward.time_c=2.0" ...]

The figure in docs/learning.md section 10 ("Trip time") is ``OUT.png --seeds 10 --noise 0
--noise 66 --reward "reward.time_c=2.0" --reward "reward.time_c=5.0;reward.hold_accel_mps2=0"``.
"""

import argparse
import sys

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import minerail.envs as me  # noqa: E402
from minerail.config import load_config  # noqa: E402
from minerail.control.baselines import PIController, command_of, run_policy  # noqa: E402
from minerail.control.min_time import t_min  # noqa: E402

BANDS = (0.25, 0.18, 0.14, 0.08, 0.05, 0.01)
REPEAT = 20  # control steps a noise draw is held (PPO's action repeat)


class NoisyPI:
    """The PI controller at ``band`` with a torque noise of ``std`` N m held for REPEAT steps
    (std 0: the PI itself)."""

    def __init__(self, cfg, band, std, seed):
        self.pi = PIController(cfg, band_mps=band)
        self.std, self.rng = float(std), np.random.default_rng(seed)
        self.k, self.noise = 0, 0.0

    def reset(self, info=None):
        self.pi.reset(info)
        self.k = 0

    def act(self, obs, info):
        torque, brake = command_of(self.pi.act(obs, info))
        if self.std > 0.0 and self.k % REPEAT == 0:
            self.noise = float(self.rng.normal(0.0, self.std))
        self.k += 1
        return torque + self.noise, brake


def band_runs(overrides, std, seeds):
    """(band, mean return, mean trip / T_min of the arrivals, arrivals) of the PI at each band
    under the reward of ``paper`` with ``overrides``."""
    cfg = load_config("paper", overrides)
    env = me.make(cfg, observation="continuous", action="continuous")
    tm = t_min(cfg)
    rows = []
    try:
        for band in BANDS:
            runs = [run_policy(env, NoisyPI(cfg, band, std, 1000 + s), seed=s) for s in seeds]
            arrived = [r for r in runs if r["end_reason"] == "destination"]
            trip = np.mean([r["time_s"] for r in arrived]) / tm if arrived else float("nan")
            rows.append((band, float(np.mean([r["return"] for r in runs])), float(trip),
                         len(arrived)))
    finally:
        env.close()
    return rows


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 1)[1])
    ap.add_argument("out", help="the figure (PNG)")
    ap.add_argument("--seeds", type=int, default=10, help="scenarios (reset seeds 0..N-1)")
    ap.add_argument("--noise", type=float, action="append", help="torque noise std, N m")
    ap.add_argument("--reward", action="append", default=[],
                    help="a reward variant: --set overrides joined by ';'")
    args = ap.parse_args(argv)
    if args.seeds < 1 or any(s < 0 for s in args.noise or []):
        ap.error("--seeds must be >= 1 and --noise >= 0")
    noises = args.noise or [0.0]
    variants = [[]] + [v.split(";") for v in args.reward]
    seeds = range(args.seeds)
    fig, axes = plt.subplots(1, len(noises), figsize=(6.2 * len(noises), 4.4), squeeze=False)
    print("| torque noise N m | reward | band m/s | trip / T_min | mean return | arrived |")
    print("|---:|---|---:|---:|---:|---:|")
    for ax, std in zip(axes[0], noises, strict=True):
        for ov in variants:
            label = "task (paper)" if not ov else ", ".join(ov)
            rows = band_runs(ov, std, seeds)
            for band, ret, trip, arrived in rows:
                print(f"| {std:g} | {label} | {band:.2f} | {trip:.3f} | {ret:.1f} | "
                      f"{arrived}/{args.seeds} |", flush=True)
            rets = np.array([r[1] for r in rows])
            ax.plot([r[2] for r in rows], rets - rets[BANDS.index(0.05)], "o-", label=label)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.axvline(1.10, color="grey", ls="--", lw=1)
        ax.set_xlabel("trip time / T_min (sudden obstacle, mu0 0.4)")
        ax.set_ylabel("mean return minus the band-0.05 PI's")
        ax.set_title(f"PI {BANDS[0]:.2f} (right) to {BANDS[-1]:.2f} m/s (left) below the "
                     f"limits,\ntorque noise {std:g} N m, {args.seeds} scenarios", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
