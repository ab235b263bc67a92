"""One error path for every command (issue 15, item 1): user errors are one line naming the
field or file, exit 2, before any work; failures during the work (disk full) one line, exit
1; a closed stdout ends quietly; missing extras name their pip extra."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from minerail import cli

SRC = str(Path(__file__).resolve().parents[1] / "src")


def run(argv, capsys):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, err


def one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("argv, words", [
    (["config", "show", "--set", "training.episodes=1e400"], "training.episodes"),
    (["config", "show", "--set", "training.episodes=nan"], "training.episodes"),
    (["config", "show", "--set", "training.seed=99999999999999999999999999"], "out of range"),
    (["config", "show", "--set", "adhesion.mu0=0.2\ntraining.seed=3"], "control character"),
    (["config", "show", "--set", "training=3"], "[training] must be a table"),
    (["config", "show", "--set", "mdp.torque_step_nm=1e-9"], "at most 100,001"),
    (["config", "show", "--config", "."], "is a folder"),
    (["simulate", "--duration", "0.1", "--torque", "nan"], "--torque"),
    (["simulate", "--duration", "0.1", "--torque", "1e400"], "--torque"),
    (["simulate", "--duration", "0.1", "--out", ""], "--out must not be empty"),
    (["sweep", "--alpha", "0.1,0.2", "--workers", "0"], "--workers = 0"),
    (["reproduce", "--seeds", "100000000"], "--seeds"),
    (["train", "--episodes", "100000000000"], "--episodes"),
    (["train", "--out", "/proc/minerail-x"], "cannot write"),
    (["fmu", "export", "/proc/x.fmu"], "cannot write"),
])
def test_user_errors_are_one_line_exit_2(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, err = run(argv, capsys)
    assert code == 2 and words in one_line(err)


def test_a_file_shaped_out_is_refused_before_the_work(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("mine")
    for argv in (["train", "--out", f], ["reproduce", "--out", f],
                 ["torque-study", "--out", f], ["sweep", "--alpha", "0.1", "--out", f]):
        code, err = run(argv, capsys)
        assert code == 2 and "is not a directory" in one_line(err)
    assert f.read_text() == "mine"


def test_disk_full_during_the_work_is_one_line_exit_1(tmp_path, capsys, monkeypatch):
    import minerail.agents.qtable as qt

    real = qt.atomic_write

    def full(path, data):
        if str(path).endswith("metrics.parquet"):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, data)

    monkeypatch.setattr(qt, "atomic_write", full)
    monkeypatch.setattr("minerail.io.atomic_write", full)
    code, err = run(["train", "--episodes", "2", "--out", tmp_path / "r", "--quiet",
                     "--set", "mdp.run_time_s=2"], capsys)
    assert code == 1 and "no space left on the device" in one_line(err)
    monkeypatch.setattr("minerail.io.atomic_write", real)
    code, _ = run(["train", "--episodes", "2", "--out", tmp_path / "r", "--quiet", "--resume",
                   "--set", "mdp.run_time_s=2"], capsys)
    assert code == 0 and (tmp_path / "r" / "manifest.json").exists()  # resume completes it


def test_a_closed_stdout_ends_quietly():
    env = {**os.environ, "PYTHONPATH": SRC}
    env.pop("MINERAIL_DEBUG", None)
    res = subprocess.run(f"{sys.executable} -m minerail.cli config show | head -1",
                         shell=True, capture_output=True, text=True, env=env, timeout=120)
    assert res.stdout.strip() == "{" and res.stderr == ""


def test_a_missing_extra_names_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # import torch -> ModuleNotFoundError
    code, err = run(["train", "--algo", "ppo", "--timesteps", "10", "--out", tmp_path / "p"],
                    capsys)
    assert code == 2 and "minerail[deep]" in one_line(err)


def test_a_bug_is_still_one_line(capsys, monkeypatch):
    import minerail.commands.config as cmd

    def boom(args):
        raise KeyError("surprise")

    monkeypatch.setattr(cmd, "_list", boom)
    code, err = run(["config", "list"], capsys)
    assert code == 1 and "internal error" in one_line(err) and "MINERAIL_DEBUG" in err


def test_every_command_module_is_registered():
    """cli.command_modules imports the subcommands' modules with plain imports (so that
    import-linter sees them), in name order; none under minerail.commands is left out."""
    import pkgutil

    import minerail.commands as pkg

    names = sorted(m.name for m in pkgutil.iter_modules(pkg.__path__)
                   if not m.name.startswith("_"))
    assert [m.__name__.rsplit(".", 1)[1] for m in cli.command_modules()] == names


@pytest.mark.parametrize("command", [["report"], ["animate", "--episode", "1"], ["compare"],
                                     ["export", "--xlsx", "x.xlsx"]])
def test_damaged_records_are_one_line_exit_2(command, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "metrics.parquet").write_bytes(b"PAR1 not a table PAR1")
    (run_dir / "traces.parquet").write_bytes(b"garbage")
    (run_dir / "manifest.json").write_text("[1, 2]")
    argv = [command[0], run_dir, *([run_dir] if command[0] == "compare" else []), *command[1:]]
    code, err = run(argv, capsys)
    assert code == 2 and ("damaged" in one_line(err) or "not a JSON object" in err)


@pytest.mark.parametrize("argv, words", [
    (["reproduce", "--schedules", ",", "--seeds", "2"], "--schedules"),
    (["reproduce", "--schedules", "ieg,ieg", "--seeds", "2"], "--schedules"),
    (["sweep", "--alpha", "0.1,0.1", "--seeds", "1"], "repeats a value"),
    (["evaluate", "--qtable", "q.npz", "--seed", "-3"], "--seed = -3"),
])
def test_nonsense_is_refused(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, err = run(argv, capsys)
    assert code == 2 and words in one_line(err)
    assert not any(tmp_path.iterdir())  # refused before anything was written
