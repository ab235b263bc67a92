"""Checkpoints: atomic files, exact resume after an interruption, and after a real SIGKILL."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from minerail.config import load_config
from minerail.errors import ConfigError
from minerail.experiments import checkpoint as ck
from minerail.experiments.train import train_run

FILES = ("metrics.parquet", "traces.parquet", "q_table.npz", "q_table.json")


def _same_files(a: Path, b: Path) -> None:
    for name in FILES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_atomic_write_replaces_whole_files_and_cleans_up(tmp_path):
    from minerail.agents.qtable import atomic_write

    target = tmp_path / "x.bin"
    atomic_write(target, b"old")
    atomic_write(target, b"new" * 1000)
    assert target.read_bytes() == b"new" * 1000
    assert [p.name for p in tmp_path.iterdir()] == ["x.bin"]


def test_checkpoint_round_trip_and_damage_detection(tmp_path):
    rng = np.random.default_rng(5)
    rng.random(3)
    state = {"episode": 7, "env_rng": ck.generator_state(rng), "agent_rng": [1, 2, 3, 4]}
    q = np.arange(6.0).reshape(2, 3)
    ck.save_checkpoint(tmp_path, state, {"q": q})
    ck.save_checkpoint(tmp_path, {**state, "episode": 8}, {"q": q + 1})
    files = sorted(p.name for p in ck.checkpoint_dir(tmp_path).iterdir())
    assert files == ["checkpoint.json", "state-00000008.npz"]  # the old arrays are gone
    (ck.checkpoint_dir(tmp_path) / ".state-00000009.npz.abc.tmp").write_bytes(b"partial")
    got, arrays = ck.load_checkpoint(tmp_path)
    assert got["episode"] == 8 and np.array_equal(arrays["q"], q + 1)
    assert not list(ck.checkpoint_dir(tmp_path).glob(".*.tmp"))
    restored = ck.restore_generator(got["env_rng"])
    assert restored.random() == rng.random()
    npz = ck.checkpoint_dir(tmp_path) / "state-00000008.npz"
    npz.write_bytes(npz.read_bytes()[:-3] + b"xyz")
    with pytest.raises(ConfigError, match="damaged"):
        ck.load_checkpoint(tmp_path)


def test_a_resumed_runs_progress_counts_the_episodes_it_has_left(tmp_path):
    from minerail.experiments.reproduce import training_jobs

    assert ck.checkpoint_episode(tmp_path / "a") == 0  # no run yet
    state = {"episode": 5, "env_rng": ck.generator_state(np.random.default_rng(0)),
             "agent_rng": [1, 2, 3, 4]}
    ck.save_checkpoint(tmp_path / "a", state, {"q": np.zeros((2, 3))})
    assert ck.checkpoint_episode(tmp_path / "a") == 5
    (tmp_path / "b" / ck.DIRNAME).mkdir(parents=True)
    (tmp_path / "b" / ck.DIRNAME / ck.STATE_JSON).write_text("{not json")
    assert ck.checkpoint_episode(tmp_path / "b") == 0  # unreadable: counted as not started
    pending = [("ieg", 0, tmp_path / "a"), ("linear", 0, tmp_path / "b")]
    cfg = load_config("paper")
    one_each = training_jobs(pending, cfg, 12, 1, 2, "local", lambda s, k: f"{s}{k}")
    assert [j.units for j in one_each] == [12 - 5, 12]
    (together,) = training_jobs(pending, cfg, 12, 2, 2, "local", lambda s, k: f"{s}{k}")
    assert together.units == 12 - 5 + 12


def _cfg():
    return load_config("paper", ["mdp.run_time_s=10", "training.checkpoint_every=3",
                                 "training.trace_every=4"])


class Crash(Exception):
    pass


def test_resume_after_an_interruption_equals_an_uninterrupted_run(tmp_path, monkeypatch):
    cfg = _cfg()
    train_run(cfg, "linear", 14, 5, tmp_path / "ref", quiet=True)
    real = ck.save_checkpoint
    calls = {"n": 0}

    def crashing(*args, **kwargs):
        calls["n"] += 1
        out = real(*args, **kwargs)
        if calls["n"] == 2:  # die right after the checkpoint of episode 6
            raise Crash
        return out

    monkeypatch.setattr(ck, "save_checkpoint", crashing)
    with pytest.raises(Crash):
        train_run(cfg, "linear", 14, 5, tmp_path / "run", quiet=True)
    monkeypatch.setattr(ck, "save_checkpoint", real)
    assert not (tmp_path / "run" / "manifest.json").exists()
    with pytest.raises(ConfigError, match="--resume"):
        train_run(cfg, "linear", 14, 5, tmp_path / "run", quiet=True)
    with pytest.raises(ConfigError, match="seed"):
        train_run(cfg, "linear", 14, 6, tmp_path / "run", quiet=True, resume=True)
    res = train_run(cfg, "linear", 14, 5, tmp_path / "run", quiet=True, resume=True)
    assert res["timings"]["resumed_from_episode"] == 6
    _same_files(tmp_path / "ref", tmp_path / "run")
    assert not (tmp_path / "run" / "checkpoint").exists()
    again = train_run(cfg, "linear", 14, 5, tmp_path / "run", quiet=True, resume=True)
    assert again["summary"] == res["summary"]  # a finished run is not redone
    with pytest.raises(ConfigError, match="finished run"):
        train_run(cfg, "linear", 14, 5, tmp_path / "run", quiet=True)


def _train_cmd(out: Path, resume: bool) -> list[str]:
    cmd = [sys.executable, "-m", "minerail.cli", "train", "--schedule", "ieg", "--episodes",
           "150", "--seed", "4", "--checkpoint-every", "4", "--trace-every", "25", "--out",
           str(out), "--quiet"]
    return cmd + (["--resume"] if resume else [])


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_is_byte_identical(tmp_path):
    ref = tmp_path / "ref"
    subprocess.run(_train_cmd(ref, False), check=True)
    run = tmp_path / "run"
    delays = np.random.default_rng(0).uniform(0.0, 0.8, size=3)
    kills = 0
    for delay in delays:
        proc = subprocess.Popen(_train_cmd(run, run.exists()), stdout=subprocess.DEVNULL)
        t0 = time.monotonic()
        while not (run / "checkpoint" / "checkpoint.json").exists() and proc.poll() is None:
            if time.monotonic() - t0 > 900:  # a guard against a hang, not a timing check
                proc.kill()
                pytest.fail("no checkpoint appeared within 900 s")
            time.sleep(0.005)
        time.sleep(delay)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            kills += 1
        proc.wait()
        if (run / "manifest.json").exists():
            break
    assert kills >= 1
    if not (run / "manifest.json").exists():
        subprocess.run(_train_cmd(run, True), check=True)
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["complete"] and manifest["episodes"] == 150
    assert manifest["timings"]["resumed_from_episode"] >= 4  # the last session resumed
    _same_files(ref, run)
