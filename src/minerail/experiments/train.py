"""The paper's training loop (Algorithm 2): one run of tabular Q-learning, resumable.

:func:`train_tabular` is the entry point of ``minerail train`` for the tabular learner (the
command resolves its :class:`TabularSpec`; the deep learners have their own entry,
:func:`minerail.experiments.deep.train_deep`) and, through :func:`train_run` and
:func:`train_group`, of ``minerail reproduce`` (in worker processes, which receive the
:class:`~minerail.config.Config` itself). Per episode:
a new scenario from the run's scenario generator, epsilon from the schedule, then the episode
on the fused compiled loop (built-in physics) or through the Gymnasium environment (external
backends, the shield, or ``training.path = "gym"``); both give identical results. Metrics per
episode, traces of every ``trace_every``-th episode (and the first and the last), atomic
checkpoints every ``checkpoint_every`` episodes; the run folder is described in
:mod:`minerail.experiments.runio`.

Seeds: the scenario generator is ``numpy.random.default_rng(seed)`` (what
``env.reset(seed=seed)`` makes); the agent's generator is child 0 of ``SeedSequence(seed)``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from minerail.agents import prng
from minerail.agents.qlearning import QLearningAgent, run_episode
from minerail.agents.qtable import save_qtable
from minerail.agents.schedules import KINDS, exploration
from minerail.analysis.metrics import MetricsStore, episode_metrics, summarize
from minerail.config import Config
from minerail.control import rewards as rw
from minerail.control import states as st
from minerail.control.task import END_NAMES, END_SIM_ERROR, END_TIME_LIMIT
from minerail.errors import ConfigError
from minerail.experiments import checkpoint as ck
from minerail.experiments import runio
from minerail.experiments.fused import N_TRACE, TRACE_FIELDS, FusedTrainer
from minerail.experiments.greedy import GreedySpec
from minerail.io import atomic_write_json, check_folder, file_record, read_manifest, write_parquet

if TYPE_CHECKING:
    from gymnasium.spaces import Discrete

    from minerail.envs.mine_loco import MineLocoEnv

# --- the Gymnasium path --------------------------------------------------------------------
class GymTrainer:
    """Episodes through ``minerail.envs.make(config=cfg)`` (TimeLimit included), with the same
    agent functions as the fused trainer. ``shield`` wraps the env with
    ``minerail.control.shield.wrap_env(env, cfg)``."""

    path = "gym"

    def __init__(self, cfg: Config, mu0: float | None = None, extreme_reward: float = math.inf,
                 shield: bool = False):
        from minerail.envs import make

        env = make(config=cfg, mu0=mu0)
        if shield:
            from minerail.control.shield import wrap_env

            env = wrap_env(env, cfg)
        self.env = env
        base = cast("MineLocoEnv", env.unwrapped)
        self.sim = base.sim
        self.cfg = base.cfg
        self.n_actions = int(cast("Discrete", base.action_space).n)
        self.max_steps = int(base.max_episode_steps)
        self.extreme_reward = float(extreme_reward)
        self.term_sums = np.zeros(rw.N_TERMS)
        self.shield_summary: dict[str, Any] | None = None

    def run(self, agent, env_rng: np.random.Generator, epsilon: float, learn: bool = True,
            capture: bool = False, scenario=None, mu0: float | None = None,
            max_steps: int | None = None):
        """One episode. Returns (end code, failed, steps, trace rows or None)."""
        self.env.unwrapped.np_random = env_rng
        sums = self.term_sums
        sums[:] = 0.0
        rows: list[tuple] | None = [] if capture else None
        names = rw.TERM_NAMES
        tmin, tstep = self.cfg.mdp.torque_min_nm, self.cfg.mdp.torque_step_nm

        def on_step(step, action, next_state, reward, info):
            terms = info["terms"]
            for i, name in enumerate(names):
                sums[i] += terms[name]
            if rows is not None:
                rows.append((step, info["time_s"], info["position_m"], info["speed_mps"],
                             info["torque_nm"], tmin + action * tstep, info["action_applied"],
                             next_state, reward, info["gap_m"]))

        options = {k: v for k, v in (("scenario", scenario), ("mu0", mu0)) if v is not None}
        res = run_episode(self.env, agent, epsilon, learn=learn, options=options or None,
                          extreme_reward=self.extreme_reward, on_step=on_step)
        self.shield_summary = res.info.get("shield")
        if res.failed:
            end = END_SIM_ERROR
        elif res.terminated:
            end = END_NAMES.index(res.info["end_reason"])
        else:
            end = END_TIME_LIMIT
        trace = None if rows is None else np.array(rows, dtype=np.float64).reshape(-1, N_TRACE)
        return end, res.failed, res.steps, trace

    def close(self) -> None:
        self.env.close()


def choose_path(cfg: Config, requested: str | None, shield: bool) -> str:
    path = requested or cfg.training.path
    if path not in ("auto", "fused", "gym"):
        raise ConfigError(f"path = {path!r} is not allowed; choose auto, fused or gym.")
    external = cfg.backend.kind != "builtin"
    if path == "fused" and (external or shield):
        raise ConfigError("the fused trainer runs the built-in physics without a shield; "
                          "use path 'gym' (or 'auto') with an external backend or --shield.")
    if path == "auto":
        path = "gym" if external or shield else "fused"
    return path


def make_trainer(cfg: Config, path: str, shield: bool = False, mu0: float | None = None):
    t = cfg.training
    if path == "fused":
        return FusedTrainer(cfg, mu0=mu0, extreme_reward=t.extreme_reward)
    return GymTrainer(cfg, mu0=mu0, extreme_reward=t.extreme_reward, shield=shield)


def traced_episodes(episodes: int, every: int, last: bool) -> list[int]:
    """The 1-based episodes whose per-step trace is kept: the first, every ``every``-th, and
    the last (if ``last``); none if ``every`` is 0 and ``last`` is off."""
    keep: set[int] = set()
    if every > 0:
        keep.add(1)
        keep.update(range(every, episodes + 1, every))
    if last:
        keep.add(episodes)
    return sorted(keep)


def effective_config(cfg: Config, schedule: str | None, episodes: int | None, seed: int | None):
    over: dict[str, Any] = {}
    if schedule is not None:
        if schedule not in KINDS:
            raise ConfigError(f"--schedule {schedule!r} is not allowed; choose one of "
                              f"{', '.join(KINDS)}.")
        over["training.schedule"] = schedule
    if episodes is not None:
        over["training.episodes"] = int(episodes)
    if seed is not None:
        over["training.seed"] = int(seed)
    return cfg.replace(**over) if over else cfg


def _check_out_dir(out: Path, resume: bool) -> dict[str, Any] | None:
    check_folder(out, "--out")
    manifest = read_manifest(out)
    has_ck = (ck.checkpoint_dir(out) / ck.STATE_JSON).exists()
    if not resume and (manifest is not None or has_ck):
        what = "a finished run" if manifest is not None else "an unfinished run"
        raise ConfigError(f"--out {str(out)!r} already holds {what}; pass --resume to "
                          "continue it or choose another --out.")
    return manifest


#: what makes a Q-learning run what it is besides its config, by setting and flag: a resume
#: takes each from the run when the command line omits it and refuses a different one
RUN_SETTINGS = {"schedule": "--schedule", "seed": "--seed", "episodes": "--episodes"}


def recorded_run(out: str | Path) -> dict[str, Any] | None:
    """The :data:`RUN_SETTINGS` and config (``config``: a Config; None for a checkpoint
    written before checkpoints carried it) of the Q-learning run in ``out``, finished
    (manifest) or not (checkpoint); None if ``out`` holds none."""
    from minerail.config import from_mapping, from_record

    out = Path(out)
    manifest = read_manifest(out)
    if manifest is not None:
        if manifest.get("algo", "qlearning") != "qlearning" or "config" not in manifest:
            return None
        rec = {k: manifest.get(k) for k in RUN_SETTINGS}
        return {**rec, "config": from_record(manifest["config"])}
    state = ck.checkpoint_state(out)
    if state is None or state.get("kind") != runio.RUN_KIND:
        return None
    raw = state.get("config_raw")
    return {**{k: state.get(k) for k in RUN_SETTINGS},
            "config": from_mapping(raw) if isinstance(raw, dict) else None}


def _check_identity(state: dict[str, Any], ident: dict[str, Any], out: Path) -> None:
    for key, value in ident.items():
        if state.get(key) != value:
            raise ConfigError(f"--resume: the run in {str(out)!r} has {key} = "
                              f"{state.get(key)!r}, not {value!r}; resume it with the same "
                              "settings or choose another --out.")


def _check_finished(out: Path, manifest: dict[str, Any]) -> None:
    bad = runio.verify_run(out, manifest)
    if bad:
        raise ConfigError(f"--resume: the finished run in {str(out)!r} is damaged ({bad}); "
                          "delete the folder to train it again, or choose another --out.")


def run_status(cfg: Config, schedule: str, episodes: int, seed: int, out: str | Path,
               shield: bool = False) -> tuple[str, str | None]:
    """What ``out`` holds for this Q-learning run: ("absent", None) nothing finished,
    ("ok", None) the finished run, intact; ("damaged", why) a finished run whose files do not
    match their recorded hashes or rows (train it again after :func:`runio.clear_run`);
    ("other", why) a run of other settings (refuse to reuse the folder)."""
    out = Path(out)
    run_cfg = effective_config(cfg, schedule, episodes, seed)
    try:
        manifest = read_manifest(out)
    except ConfigError as exc:
        return "damaged", str(exc)
    if manifest is None:
        return "absent", None
    ident = runio.run_identity(run_cfg, shield)
    for key, value in ident.items():
        if manifest.get(key) != value:
            return "other", f"its {key} is {manifest.get(key)!r}, not {value!r}"
    bad = runio.verify_run(out, manifest)
    return ("damaged", bad) if bad else ("ok", None)


@dataclass(frozen=True)
class TabularSpec:
    """One tabular Q-learning run, resolved (:func:`tabular_spec`): ``cfg`` with the run's
    schedule, episodes and seed in ``[training]``, the run folder, the training path
    (``"fused"`` or ``"gym"``), whether it trains behind the shield, whether it continues
    the folder's run, and its greedy evaluation (None: none)."""

    cfg: Config
    out: Path
    path: str
    shield: bool = False
    resume: bool = False
    greedy: GreedySpec | None = None


def tabular_spec(cfg: Config, out: str | Path, schedule: str | None = None,
                 episodes: int | None = None, seed: int | None = None, *,
                 path: str | None = None, shield: bool = False, resume: bool = False,
                 greedy: GreedySpec | None = None) -> TabularSpec:
    """The :class:`TabularSpec` of a run, checked: ``schedule``, ``episodes`` and ``seed``
    override ``cfg``'s ``[training]`` (None keeps the config's), ``path`` (None:
    ``training.path``) is resolved with :func:`choose_path`."""
    cfg = effective_config(cfg, schedule, episodes, seed)
    return TabularSpec(cfg, Path(out), choose_path(cfg, path, shield), bool(shield),
                       bool(resume), greedy)


def train_run(cfg: Config, schedule: str | None = "ieg", episodes: int | None = 500,
              seed: int | None = 0, out_dir: str | Path = "runs/train", resume: bool = False,
              quiet: bool = False, *, path: str | None = None, shield: bool = False,
              progress: Callable[[int], None] | None = None,
              greedy: GreedySpec | None = None) -> dict[str, Any]:
    """:func:`train_tabular` of the run these settings make (:func:`tabular_spec`)."""
    return train_tabular(tabular_spec(cfg, out_dir, schedule, episodes, seed, path=path,
                                      shield=shield, resume=resume, greedy=greedy),
                         quiet=quiet, progress=progress)


def train_tabular(spec: TabularSpec, *, quiet: bool = False,
                  progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Train one Q-learning run and write its folder; return a JSON-able record of it.

    With ``spec.resume`` the run continues from its last checkpoint (or returns at once if
    finished) and ends with the same files, byte for byte, as an uninterrupted run.
    ``progress(n)`` is called with the number of episodes finished since its last call.
    ``spec.greedy`` evaluates the table greedily every K episodes into the run folder's
    ``greedy/``. (The deep RL agents train through
    :func:`minerail.experiments.deep.train_deep`.)
    """
    cfg, out, shield, resume = spec.cfg, spec.out, spec.shield, spec.resume
    t = cfg.training
    manifest = _check_out_dir(out, resume)
    ident = runio.run_identity(cfg, shield)
    if manifest is not None:  # resume of a finished run: nothing to do
        _check_identity(manifest, ident, out)
        _check_finished(out, manifest)
        ck.remove_checkpoint(out)  # in case a kill came between the manifest and the cleanup
        if progress is not None:
            progress(t.episodes)
        return _result(manifest, out)

    wall0 = time.perf_counter()
    trainer = make_trainer(cfg, spec.path, shield)
    backend = getattr(getattr(trainer, "sim", None), "backend", None)
    keep_log_in = getattr(backend, "keep_log_in", None)
    if keep_log_in is not None:  # the FMU's own log stays with the run
        keep_log_in(out)
    try:
        return _train_loop(cfg, trainer, out, ident, resume, quiet, progress, wall0, shield,
                           spec.greedy)
    finally:
        trainer.close()


def train_group(cfg: Config, runs: Sequence[tuple[str, int, str | Path]] = (),
                episodes: int | None = 500, resume: bool = False, quiet: bool = False, *,
                lanes: int | None = None, progress: Callable[[int], None] | None = None,
                on_run_done: Callable[[dict[str, Any]], None] | None = None,
                greedy: GreedySpec | None = None) -> list[dict[str, Any]]:
    """Train several Q-learning runs of one config, ``runs`` = [(schedule, seed, out_dir)],
    stepped together on a :class:`~minerail.experiments.fused.LaneTrainer` (one lane per run,
    at most ``lanes`` at a time; None: all). Every run ends with the same files, byte for
    byte, as :func:`train_run` of that schedule and seed alone, and resumes the same way. A
    config that the fused trainer cannot run (an external backend, ``training.path = "gym"``)
    trains the runs one after the other with :func:`train_run`. Returns the runs' records in
    the order given; ``on_run_done(record)`` is called as each finishes."""
    base = effective_config(cfg, None, episodes, None)
    keys = [(str(sched), int(seed)) for sched, seed, _ in runs]
    if len(set(keys)) != len(keys):
        raise ConfigError("train_group: a (schedule, seed) pair is given twice.")
    dirs = [Path(out_dir).resolve() for _, _, out_dir in runs]
    if len(set(dirs)) != len(dirs):
        raise ConfigError("train_group: two runs are given the same out_dir.")
    if lanes is not None and lanes < 1:
        raise ConfigError(f"lanes = {lanes} must be >= 1.")
    specs = []
    for sched, seed, out_dir in runs:
        run_cfg = effective_config(base, sched, None, seed)
        specs.append((run_cfg, Path(out_dir)))
    results: dict[int, dict[str, Any]] = {}

    def done(i: int, res: dict[str, Any]) -> None:
        results[i] = res
        if on_run_done is not None:
            on_run_done(res)

    if choose_path(base, None, False) != "fused":
        for i, (run_cfg, out) in enumerate(specs):
            spec = tabular_spec(run_cfg, out, resume=resume, greedy=greedy)
            done(i, train_tabular(spec, quiet=quiet, progress=progress))
        return [results[i] for i in range(len(specs))]
    pending = []
    for i, (run_cfg, out) in enumerate(specs):
        t = run_cfg.training
        manifest = _check_out_dir(out, resume)
        ident = runio.run_identity(run_cfg, shield=False)
        if manifest is not None:  # finished before
            _check_identity(manifest, ident, out)
            _check_finished(out, manifest)
            ck.remove_checkpoint(out)
            if progress is not None:
                progress(t.episodes)
            done(i, _result(manifest, out))
        else:
            if resume:  # every checkpoint checked before any training starts
                _load_resume(out, ident, t.episodes)
            pending.append((i, run_cfg, out, ident))
    width = len(pending) if lanes is None else min(lanes, len(pending))
    for g0 in range(0, len(pending), max(width, 1)):
        _train_lanes(pending[g0:g0 + width], base, quiet, resume, progress, done, greedy)
    return [results[i] for i in range(len(specs))]


def _train_lanes(group, base, quiet: bool, resume: bool, progress, done,
                 greedy: GreedySpec | None = None) -> None:
    from minerail.experiments.fused import LaneTrainer

    wall0 = time.perf_counter()
    t = base.training
    lt = LaneTrainer(base, len(group), extreme_reward=t.extreme_reward)
    try:
        c0 = time.perf_counter()
        _warm_up_lanes(lt)
        compile_s = time.perf_counter() - c0
        bar = _progress_bar(sum(r.training.episodes for _, r, _, _ in group), 0, quiet,
                            f"{len(group)} runs in lanes")
        runs = []
        for lane, (_i, run_cfg, out, ident) in enumerate(group):
            run = _Run(run_cfg, lt.n_actions, out, ident, resume, progress, greedy)
            lt.adopt(lane, run.agent)
            runs.append(run)
            if bar is not None:
                bar.update(run.start)

        def begin(lane: int) -> bool:
            run = runs[lane]
            nxt = run.next_episode()
            if nxt is None:
                return False
            lt.start(lane, run.env_rng, nxt[0], capture=nxt[1])
            return True

        t0 = time.perf_counter()
        finished = 0
        for lane in range(len(runs)):
            if not begin(lane):
                finished += 1
                _finish_lane(runs[lane], lt, lane, group[lane], compile_s, t0, wall0, done)
        while finished < len(runs):
            for lane, end, failed, steps, rows in lt.step():
                run = runs[lane]
                sim = lt.lanes[lane].sim
                run.record(sim, end, failed, steps, rows, lt.lanes[lane].term_sums)
                if bar is not None:
                    bar.update(1)
                if not begin(lane):
                    finished += 1
                    _finish_lane(run, lt, lane, group[lane], compile_s, t0, wall0, done)
        if bar is not None:
            bar.close()
    finally:
        lt.close()


def _finish_lane(run: _Run, lt, lane: int, entry, compile_s: float, t0: float, wall0: float,
                 done) -> None:
    i, run_cfg, out, ident = entry
    train_s = time.perf_counter() - t0
    done(i, _finish(run_cfg, lt.cfg, lt.path, out, ident, run,
                    {"compile_s": compile_s, "train_s": train_s, "steps": run.steps_done,
                     "steps_per_s": run.steps_done / train_s if train_s > 0 else None,
                     "lanes": len(lt.lanes), "resumed_from_episode": run.start,
                     "wall_s": time.perf_counter() - wall0}, False))


def _warm_up_lanes(lt) -> None:
    """Compile (or load) the lanes kernel on a throwaway agent and episode of two steps (the
    first run's agent replaces it in lane 0)."""
    t = lt.cfg.training
    scratch = QLearningAgent(st.N_STATES, lt.n_actions, alpha=t.alpha, gamma=t.gamma, seed=0,
                             bootstrap_on_terminal=t.bootstrap_on_terminal)
    lt.adopt(0, scratch)
    lt.start(0, np.random.default_rng(0), 0.5, capture=True, max_steps=2)
    while lt.step():
        pass


def _load_resume(out: Path, ident: dict[str, Any], n_ep: int):
    """The run folder's last checkpoint, checked against the run's identity: (state, arrays,
    metrics so far), or None if it has none."""
    loaded = ck.load_checkpoint(out)
    if loaded is None:
        return None
    state, arrays = loaded
    _check_identity(state, ident, out)
    ck.restore_agent_words(state.get("agent_rng"))  # refused if degenerate, before any work
    ck.restore_generator(state.get("env_rng"))
    if not 0 <= int(state["episode"]) <= n_ep:
        raise ConfigError(f"checkpoint in {str(out)!r} is at episode {state['episode']} of "
                          f"{n_ep}; start a new run.")
    try:
        store = MetricsStore.from_arrays(n_ep, arrays)
    except (KeyError, ValueError, IndexError, TypeError) as exc:
        raise ConfigError(f"checkpoint in {str(out)!r} has malformed metric arrays ({exc}); "
                          "start a new run.") from None
    if store.count != int(state["episode"]):
        raise ConfigError(f"checkpoint in {str(out)!r} is inconsistent (episode "
                          f"{state['episode']}, {store.count} metric rows); start a new run.")
    return state, arrays, store


class _Run:
    """One Q-learning run's bookkeeping around episodes computed elsewhere (by a trainer, or a
    lane of a :class:`~minerail.experiments.fused.LaneTrainer`): the agent and the scenario
    generator, the schedule, metrics, traces, checkpoints and the run folder. With ``resume``
    it continues from the folder's last checkpoint."""

    def __init__(self, cfg: Config, n_actions: int, out: Path, ident: dict[str, Any], resume: bool,
                 progress, greedy: GreedySpec | None = None):
        self.greedy = greedy
        t = cfg.training
        self.cfg, self.out, self.ident, self.progress = cfg, out, ident, progress
        self.n_ep = t.episodes
        self.agent = QLearningAgent(st.N_STATES, n_actions, alpha=t.alpha, gamma=t.gamma,
                                    seed=t.seed, bootstrap_on_terminal=t.bootstrap_on_terminal)
        self.env_rng = np.random.default_rng(t.seed)
        self.store = MetricsStore(self.n_ep)
        self.start = 0
        loaded = _load_resume(out, ident, self.n_ep) if resume else None
        if loaded is not None:
            state, arrays, self.store = loaded
            self.agent.set_q(arrays["q"])
            self.agent.rng = ck.restore_agent_words(state["agent_rng"])
            self.env_rng = ck.restore_generator(state["env_rng"])
            self.start = int(state["episode"])
        out.mkdir(parents=True, exist_ok=True)
        self.traced = traced_episodes(self.n_ep, t.trace_every, t.trace_last)
        self._traced = set(self.traced)
        self._sched_kw = {"constant_level": t.eps_constant_level, "decay_rate": t.eps_decay_rate}
        self.k = self.start  # episodes done
        self.steps_done = 0
        self.eps = math.nan

    def next_episode(self) -> tuple[float, bool] | None:
        """(epsilon, capture the trace) of the next episode, None when the run is complete."""
        if self.k >= self.n_ep:
            return None
        t = self.cfg.training
        self.eps = exploration(t.schedule, self.k, self.n_ep, t.eps_initial, t.eps_final,
                               **self._sched_kw)
        return self.eps, (self.k + 1) in self._traced

    def record(self, sim, end: int, failed: bool, steps: int, rows, term_sums,
               shield_summary=None) -> dict[str, Any]:
        """Book the episode just run (its final task state in ``sim``); returns its metrics."""
        episode = self.k + 1
        self.k = episode
        self.steps_done += steps
        row = episode_metrics(sim, episode, self.eps, end, failed, term_sums, shield_summary)
        self.store.append(row)
        out, t = self.out, self.cfg.training
        if self.greedy is not None and self.greedy.due(episode, self.n_ep):
            from minerail.experiments import greedy

            greedy.save(out, greedy.evaluate(self.cfg, self.agent.q.copy(), self.greedy,
                                             episode))
        if rows is not None:
            ck.save_trace_part(out, episode, {"rows": rows, "mu0": np.array([sim.mu0])})
        if episode == self.n_ep or (t.checkpoint_every and episode % t.checkpoint_every == 0):
            _save_checkpoint(out, self.ident, episode, self.agent, self.env_rng, self.store,
                             self.cfg.raw)
        if self.progress is not None:
            self.progress(1)
        return row


def _train_loop(cfg: Config, trainer, out: Path, ident: dict[str, Any], resume: bool, quiet: bool,
                progress, wall0: float, shield: bool,
                greedy: GreedySpec | None = None) -> dict[str, Any]:
    t = cfg.training
    run = _Run(cfg, trainer.n_actions, out, ident, resume, progress, greedy)
    c0 = time.perf_counter()
    _warm_up(trainer)
    compile_s = time.perf_counter() - c0
    bar = _progress_bar(run.n_ep, run.start, quiet, f"{t.schedule} seed {t.seed}")
    t0 = time.perf_counter()
    while (nxt := run.next_episode()) is not None:
        eps, capture = nxt
        end, failed, steps, rows = trainer.run(run.agent, run.env_rng, eps, capture=capture)
        row = run.record(trainer.sim, end, failed, steps, rows, trainer.term_sums,
                         trainer.shield_summary)
        if bar is not None:
            bar.update(1)
            if run.k % 10 == 0 or run.k == run.n_ep:
                bar.set_postfix(eps=f"{eps:.3f}", ret=f"{row['return']:.1f}",
                                end=_end_label(end), refresh=False)
    train_s = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    result = _finish(cfg, trainer.cfg, trainer.path, out, ident, run,
                     {"compile_s": compile_s, "train_s": train_s, "steps": run.steps_done,
                      "steps_per_s": run.steps_done / train_s if train_s > 0 else None,
                      "resumed_from_episode": run.start,
                      "wall_s": time.perf_counter() - wall0}, shield)
    # an external simulator's own words for its last failure, for the closing lines
    error = getattr(getattr(trainer.sim, "backend", None), "last_error", "") or ""
    if error and (result.get("summary") or {}).get("failed_episodes"):
        result["backend_error"] = " ".join(str(error).split())[:300]
    return result


def _end_label(code: int) -> str:
    from minerail.control.task import END_LABELS

    return END_LABELS[code]


def _warm_up(trainer) -> None:
    """Compile (or load from numba's cache) the episode kernel on throwaway state, so that the
    timings measure training; the next reset restarts the task from scratch."""
    if trainer.path != "fused":
        return
    scratch = QLearningAgent(st.N_STATES, trainer.n_actions, seed=0)
    trainer.run(scratch, np.random.default_rng(0), 0.5, capture=True, max_steps=2)


def _save_checkpoint(out: Path, ident: dict[str, Any], episode: int, agent, env_rng,
                     store: MetricsStore, config_raw: dict[str, Any]) -> None:
    # the config rides along (not part of the identity checked) so that a plain
    # ``train --resume`` can continue the run with it (:func:`recorded_run`)
    state = {**ident, "episode": episode, "agent_rng": prng.state_to_json(agent.rng),
             "env_rng": ck.generator_state(env_rng), "config_raw": config_raw}
    ck.save_checkpoint(out, state, {"q": agent.q, **store.arrays()})


def _progress_bar(total: int, initial: int, quiet: bool, desc: str):
    if quiet:
        return None
    from minerail import progress

    return progress.bar(total, desc, unit="ep", initial=initial, mininterval=0.1)


def qtable_meta(cfg: Config, task_cfg: Config, schedule: str | None, seed: int | None,
                episodes: int | None) -> dict[str, Any]:
    m = task_cfg.mdp
    return {
        "state_names": list(st.STATE_NAMES),
        "action_grid": {"torque_min_nm": m.torque_min_nm, "torque_max_nm": m.torque_max_nm,
                        "torque_step_nm": m.torque_step_nm},
        "config_name": cfg.name,
        "config_hash": cfg.hash(),
        "task_hash": runio.task_hash(task_cfg),
        "schedule": schedule, "seed": seed, "episodes": episodes,
        "alpha": cfg.training.alpha, "gamma": cfg.training.gamma,
    }


def _finish(cfg: Config, task_cfg: Config, path: str, out: Path, ident, run: _Run,
            timings: dict[str, Any], shield: bool) -> dict[str, Any]:
    import pandas as pd

    t = cfg.training
    const = {"schedule": t.schedule, "seed": t.seed}
    metrics = run.store.frame(**const)
    records = {runio.METRICS: write_parquet(out / runio.METRICS, metrics)}
    parts = []
    for episode in run.traced:
        part = ck.load_trace_part(out, episode)
        rows = part["rows"]
        frame = pd.DataFrame(rows, columns=list(TRACE_FIELDS))
        for name in ("step", "action", "state"):
            frame[name] = frame[name].astype(np.int64)
        frame.insert(0, "episode", np.int64(episode))
        frame["mu0"] = float(part["mu0"][0])
        parts.append(frame)
    traces = (pd.concat(parts, ignore_index=True) if parts else
              pd.DataFrame(columns=["episode", *TRACE_FIELDS, "mu0"]))
    traces.insert(0, "seed", t.seed)
    traces.insert(0, "schedule", t.schedule)
    records[runio.TRACES] = write_parquet(out / runio.TRACES, traces)
    grid = task_cfg.mdp.action_grid()
    save_qtable(out / runio.QTABLE, run.agent.q, qtable_meta(cfg, task_cfg, t.schedule, t.seed,
                                                              t.episodes), actions_nm=grid)
    for name in (runio.QTABLE, runio.QTABLE_META):
        records[name] = file_record(out / name)
    summary = summarize(metrics)
    manifest = {
        **ident,
        "complete": True,
        "algo": "qlearning",
        "path": path,
        "config": cfg.to_dict(),
        "config_hash": cfg.hash(),
        "task_hash": runio.task_hash(task_cfg),
        "traced_episodes": run.traced,
        "files": {"metrics": runio.METRICS, "traces": runio.TRACES,
                  "q_table": runio.QTABLE, "q_table_meta": runio.QTABLE_META},
        "file_records": records,  # sha256, bytes, rows: verified on every resume
        "timings": timings,
        "summary": summary,
        "created_unix": time.time(),
        **runio.environment_record(cfg),
    }
    atomic_write_json(out / runio.MANIFEST, manifest)
    ck.remove_checkpoint(out)
    return _result(manifest, out)


def _result(manifest: dict[str, Any], out: Path) -> dict[str, Any]:
    return {"out_dir": str(out), "schedule": manifest.get("schedule"),
            "seed": manifest.get("seed"), "episodes": manifest.get("episodes"),
            "path": manifest.get("path"), "summary": manifest.get("summary"),
            "timings": manifest.get("timings"),
            "files": {k: str(out / v) for k, v in manifest.get("files", {}).items()}}


# --- evaluation of a saved Q-table ---------------------------------------------------------
def evaluate_qtable(cfg: Config, qtable: str | Path, episodes: int = 10, seed: int = 0,
                    path: str | None = None, scenario: str | None = None,
                    mu0: float | None = None, shield: bool = False):
    """Run the greedy policy of a saved Q-table for ``episodes`` new scenarios (no learning,
    no exploration; ties broken by the generator of ``seed``). Returns (metrics DataFrame,
    notes): the notes say where the evaluation task differs from the training task."""
    from minerail.agents.qtable import load_qtable

    if episodes < 1:
        raise ConfigError(f"--episodes = {episodes} must be at least 1.")

    q, meta = load_qtable(qtable)
    run_path = choose_path(cfg, path, shield)
    trainer = make_trainer(cfg, run_path, shield, mu0=mu0)
    notes = []
    try:
        if q.shape != (st.N_STATES, trainer.n_actions):
            raise ConfigError(f"--qtable {str(qtable)!r} has shape {q.shape}, but this config's "
                              f"task has {st.N_STATES} states x {trainer.n_actions} actions; "
                              "evaluate with the action grid it was trained on.")
        grid = meta.get("action_grid") or {}
        m = trainer.cfg.mdp
        mine = {"torque_min_nm": m.torque_min_nm, "torque_max_nm": m.torque_max_nm,
                "torque_step_nm": m.torque_step_nm}
        if grid and grid != mine:
            raise ConfigError(f"--qtable action grid {grid} differs from the config's {mine}.")
        if meta.get("task_hash") not in (None, runio.task_hash(trainer.cfg)):
            notes.append("the evaluation task differs from the training task (config "
                         f"{meta.get('config_name')!r}, task hash {meta.get('task_hash')})")
        agent = QLearningAgent(st.N_STATES, trainer.n_actions, seed=seed, q=q)
        env_rng = np.random.default_rng(seed)
        store = MetricsStore(episodes)
        for k in range(episodes):
            end, failed, _, _ = trainer.run(agent, env_rng, 0.0, learn=False, scenario=scenario)
            store.append(episode_metrics(trainer.sim, k + 1, 0.0, end, failed,
                                         trainer.term_sums, trainer.shield_summary))
    finally:
        trainer.close()
    return store.frame(seed=seed), notes
