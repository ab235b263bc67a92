"""Crafted run folders: nothing is written or deleted outside the output folder, links are
never followed, and nothing on resume is trusted that its hashes and row counts do not vouch
for (issue 15, items 2 and 3)."""

import json
from pathlib import Path

import numpy as np
import pytest

from minerail import cli
from minerail import io as mio
from minerail.config import load_config
from minerail.errors import ConfigError
from minerail.experiments import checkpoint as ck
from minerail.experiments.reproduce import DONE_MARK, verified_runs
from minerail.experiments.train import run_status, train_run

FAST = ["mdp.run_time_s=3"]


def _cfg():
    return load_config("paper", FAST)


def _train(out: Path, episodes: int = 3, seed: int = 0) -> dict:
    return train_run(_cfg(), "ieg", episodes, seed, out, quiet=True)


def _main(argv, capsys):
    code = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


def test_safe_name_and_inside():
    assert mio.safe_name("../../../x") == "x"
    assert mio.safe_name("ieg") == "ieg"
    assert "/" not in mio.safe_name("a/b\\c") and not mio.safe_name("..").startswith(".")
    with pytest.raises(ConfigError, match="outside"):
        mio.inside("/tmp/a", "/tmp/a/../b.png")
    assert mio.inside("/tmp/a", "/tmp/a/figures/x.png")


def test_a_linked_checkpoint_folder_is_refused_and_the_users_files_survive(tmp_path, capsys):
    user = tmp_path / "user"
    user.mkdir()
    (user / "thesis.tex").write_text("precious")
    (user / "state-00000001.npz").write_text("also precious")
    out = tmp_path / "run"
    out.mkdir()
    (out / "checkpoint").symlink_to(user)
    code, err = _main(["train", "--episodes", "2", "--out", out, "--quiet",
                       "--set", FAST[0]], capsys)
    assert code == 2 and "symbolic link" in err and "checkpoint" in err
    assert sorted(p.name for p in user.iterdir()) == ["state-00000001.npz", "thesis.tex"]
    ck.remove_checkpoint(out)  # never follows the link
    assert (user / "thesis.tex").read_text() == "precious"


def test_remove_checkpoint_deletes_only_its_own_files(tmp_path):
    ckd = tmp_path / "checkpoint"
    ckd.mkdir()
    for name in ("checkpoint.json", "state-00000005.npz", "trace-00000001.npz", "notes.txt"):
        (ckd / name).write_text("x")
    ck.remove_checkpoint(tmp_path)
    assert [p.name for p in ckd.iterdir()] == ["notes.txt"]


def test_a_checkpoint_naming_a_file_outside_is_refused(tmp_path):
    rng = np.random.default_rng(1)
    state = {"episode": 1, "env_rng": ck.generator_state(rng), "agent_rng": [1, 2, 3, 4]}
    ck.save_checkpoint(tmp_path, state, {"q": np.zeros((2, 2))})
    path = tmp_path / "checkpoint" / "checkpoint.json"
    doc = json.loads(path.read_text())
    outside = tmp_path.parent / "outside.npz"
    outside.write_bytes((tmp_path / "checkpoint" / doc["npz_file"]).read_bytes())
    doc["npz_file"] = "../../outside.npz"
    path.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="npz_file"):
        ck.load_checkpoint(tmp_path)
    assert outside.exists()


@pytest.mark.parametrize("which", ["env", "agent"])
def test_a_zero_generator_state_is_refused(tmp_path, which):
    out = tmp_path / "run"
    cfg = _cfg()
    from minerail.experiments import train as tr

    real = tr._finish
    tr._finish = lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt())
    try:
        with pytest.raises(KeyboardInterrupt):
            train_run(cfg, "ieg", 3, 0, out, quiet=True)
    finally:
        tr._finish = real
    path = out / "checkpoint" / "checkpoint.json"
    doc = json.loads(path.read_text())
    if which == "env":
        doc["env_rng"]["state"] = {"state": 0, "inc": 0}
    else:
        doc["agent_rng"] = [0, 0, 0, 0]
    path.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="generator state"):
        train_run(cfg, "ieg", 3, 0, out, resume=True, quiet=True)


def test_a_finished_run_with_a_deleted_qtable_is_refused_on_resume(tmp_path, capsys):
    out = tmp_path / "run"
    _train(out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["file_records"]) == {"metrics.parquet", "traces.parquet",
                                              "q_table.npz", "q_table.json"}
    assert manifest["file_records"]["metrics.parquet"]["rows"] == 3
    (out / "q_table.npz").unlink()
    code, err = _main(["train", "--episodes", "3", "--seed", "0", "--out", out, "--resume",
                       "--quiet", "--set", FAST[0]], capsys)
    assert code == 2 and "damaged" in err and "q_table.npz is missing" in err


def test_a_truncated_metrics_file_is_found_and_the_run_trained_again(tmp_path):
    out = tmp_path / "runs" / "ieg-seed0"
    _train(out)
    (out / DONE_MARK).write_text(json.dumps({"schedule": "ieg", "seed": 0, "episodes": 3}))
    good = (out / "metrics.parquet").read_bytes()
    assert run_status(_cfg(), "ieg", 3, 0, out) == ("ok", None)
    done, pending, _ = verified_runs([(_cfg(), "ieg", 0, out)], 3, True, "test")
    assert list(done) == ["ieg-seed0"] and pending == []
    (out / "metrics.parquet").write_bytes(good[: len(good) // 2])
    (out / "notes.txt").write_text("mine")
    status, why = run_status(_cfg(), "ieg", 3, 0, out)
    assert status == "damaged" and "metrics.parquet" in why
    done, pending, _ = verified_runs([(_cfg(), "ieg", 0, out)], 3, True, "test")
    assert done == {} and pending == [("ieg", 0, out)]
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]  # only our files cleared
    _train(out)
    assert (out / "metrics.parquet").read_bytes() == good  # trained again, same bytes


def test_a_folder_of_other_settings_is_refused(tmp_path):
    out = tmp_path / "runs" / "ieg-seed0"
    _train(out)
    other = load_config("paper", [*FAST, "training.alpha=0.3"])
    status, why = run_status(other, "ieg", 3, 0, out)
    assert status == "other" and "identity_hash" in why
    with pytest.raises(ConfigError, match="other settings"):
        verified_runs([(other, "ieg", 0, out)], 3, True, "sweep")


def test_a_done_mark_of_another_run_is_not_trusted(tmp_path):
    out = tmp_path / "runs" / "ieg-seed0"
    _train(out)
    (out / DONE_MARK).write_text(json.dumps({"schedule": "ieg", "seed": 0, "episodes": 99}))
    done, pending, _ = verified_runs([(_cfg(), "ieg", 0, out)], 3, True, "test")
    assert done == {} and pending == [("ieg", 0, out)]


def test_report_writes_fig10_of_a_hostile_schedule_name_inside_the_run(tmp_path):
    import pandas as pd

    from minerail.analysis.report import build_figures

    cfg = _cfg()
    metrics = pd.DataFrame({"schedule": ["../../../x"] * 2, "seed": [0, 0], "episode": [1, 2],
                            "return": [1.0, 2.0], "safety_index_m": [0.0, 1.0],
                            "obstacle_met": [True, True]})
    traces = pd.DataFrame({"schedule": ["../../../x"] * 2, "seed": [0, 0], "episode": [2, 2],
                           "step": [0, 1], "time_s": [0.0, 0.01], "position_m": [0.0, 0.1],
                           "speed_mps": [0.0, 0.1], "gap_m": [np.nan, np.nan]})
    figs_dir = tmp_path / "run" / "figures"
    with pytest.raises(ConfigError, match="schedule"):  # after fig10, at the schedules figure
        build_figures(metrics, traces, cfg, 2, figs_dir)
    assert (figs_dir / "fig10_speed_position_x.png").is_file()
    assert not (tmp_path / "x.png").exists()
    assert not any(tmp_path.parent.glob("fig10_speed_position_*"))
