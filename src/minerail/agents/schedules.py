"""Exploration schedules: the probability of a random action in an episode (paper eqs. 4 to
6; docs/learning.md section 1).

Let ``x = episode / max_episodes`` with the episode counted from 0, so the first episode has
x = 0 and the last x = (N - 1) / N. The paper's eqs. (4) to (6) are

- linear: eps1 = (eps_initial - eps_final) (1 - x)
- IEG:    eps2 = (eps_initial - eps_final) (0.5 + sqrt(0.25 - x^2))        for x in [0, 0.5]
          eps2 = (eps_initial - eps_final) (0.5 - sqrt(0.25 - (1 - x)^2))  for x in (0.5, 1]

With Table 5's eps_initial = 0.01 and eps_final = 1 both are negative: read literally they are
not probabilities. Our reading: the table's epsilons are the probabilities of *exploiting*
(0.01 greedy at the start, 1.0 at the end), so the probability of a random action is the
magnitude ``|eps_final - eps_initial| g(x)``: 0.99 at the start falling to 0 at the end, with
``g(x) = 1 - x`` (linear) or the two quarter circles (IEG). IEG explores more than linear
before the middle of the run and less after it; both spend the same exploration on average
(the mean of g over [0, 1] is 1/2 for both).

For comparison: ``constant`` (g = ``constant_level``, 1/2 by default: the same average
exploration as linear and IEG, spread evenly) and ``exponential`` (g = exp(-decay_rate x)).
"""

from __future__ import annotations

import math

import numpy as np

from minerail.config import SCHEDULES as KINDS
from minerail.errors import ConfigError


def shape(kind: str, x: float, constant_level: float = 0.5, decay_rate: float = 5.0) -> float:
    """g(x) in [0, 1] of schedule ``kind`` at run fraction ``x`` in [0, 1]."""
    if not 0.0 <= x <= 1.0:
        raise ConfigError(f"schedule position x = {x} must lie in [0, 1].")
    if kind == "linear":
        return 1.0 - x
    if kind == "ieg":
        if x <= 0.5:
            return 0.5 + math.sqrt(0.25 - x * x)
        return 0.5 - math.sqrt(max(0.0, 0.25 - (1.0 - x) ** 2))
    if kind == "constant":
        return constant_level
    if kind == "exponential":
        return math.exp(-decay_rate * x)
    raise ConfigError(f"schedule {kind!r} is not allowed; choose one of {', '.join(KINDS)}.")


def exploration(kind: str, episode: int, max_episodes: int, eps_initial: float = 0.01,
                eps_final: float = 1.0, *, constant_level: float = 0.5,
                decay_rate: float = 5.0) -> float:
    """Probability of a random action in ``episode`` (0-based) of a run of ``max_episodes``.

    >>> round(exploration("linear", 0, 500), 4), round(exploration("ieg", 250, 500), 4)
    (0.99, 0.495)
    """
    if max_episodes < 1:
        raise ConfigError(f"max_episodes = {max_episodes} must be at least 1.")
    if not 0 <= episode <= max_episodes:
        raise ConfigError(f"episode = {episode} must lie in [0, max_episodes = {max_episodes}].")
    for name, value in (("eps_initial", eps_initial), ("eps_final", eps_final)):
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"{name} = {value} must lie in [0, 1].")
    p = abs(eps_final - eps_initial) * shape(kind, episode / max_episodes, constant_level,
                                             decay_rate)
    return min(1.0, max(0.0, p))


def schedule_array(kind: str, max_episodes: int, eps_initial: float = 0.01,
                   eps_final: float = 1.0, **kwargs) -> np.ndarray:
    """The random-action probability of every episode 0..max_episodes-1."""
    return np.array([exploration(kind, e, max_episodes, eps_initial, eps_final, **kwargs)
                     for e in range(max_episodes)])


def plot_schedules(max_episodes: int = 500, eps_initial: float = 0.01, eps_final: float = 1.0,
                   kinds: tuple[str, ...] = KINDS, **kwargs):
    """Figure of the schedules against the episode (matplotlib Figure, Agg backend)."""
    from minerail.io import pyplot

    plt = pyplot()

    styles = {"ieg": ("#d62728", "-"), "linear": ("#1f77b4", "-"),
              "constant": ("#2ca02c", "--"), "exponential": ("#9467bd", ":")}
    labels = {"ieg": "IEG (eqs. 5-6)", "linear": "linear (eq. 4)",
              "constant": "constant", "exponential": "exponential"}
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    episodes = np.arange(1, max_episodes + 1)
    for kind in kinds:
        color, ls = styles.get(kind, ("k", "-"))
        ax.plot(episodes, schedule_array(kind, max_episodes, eps_initial, eps_final, **kwargs),
                color=color, ls=ls, lw=1.6, label=labels.get(kind, kind))
    ax.axvline(max_episodes / 2, color="0.6", lw=0.8)
    ax.set_xlabel("episode")
    ax.set_ylabel("probability of a random action")
    ax.set_title(f"Exploration schedules (eps_initial={eps_initial:g}, "
                 f"eps_final={eps_final:g}, {max_episodes} episodes)")
    ax.set_xlim(0, max_episodes)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig
