"""The evaluation outputs of a reproduce run, recomputed from its records: greedy
evaluation, compare's refusals, the Excel export, the HTML report, the animation's end label
and the sensitivity study."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from minerail.analysis import figures as figs
from minerail.analysis.animation import end_text
from minerail.analysis.report import (
    GREEDY_FILE,
    markdown_to_html,
    paper_windows,
    summarise,
    verdict,
    windows_scaled,
)
from minerail.cli import main
from minerail.config import load_config
from minerail.control.task import END_LABELS
from minerail.errors import ConfigError
from minerail.experiments import greedy
from minerail.experiments.reproduce import ReproduceOptions, reproduce

SMALL = ["mdp.run_time_s=20", "training.trace_every=5"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "run"
    summary = reproduce(load_config("paper", SMALL),
                        ReproduceOptions(seeds=3, episodes=10, quiet=True, workers=2,
                                         greedy_every=4, greedy_scenarios=3), out)
    return out, summary


def test_greedy_evaluations_are_recorded_and_summarised(run):
    out, summary = run
    g = pd.read_parquet(out / GREEDY_FILE)
    # episodes 4, 8 and the last (10), 3 scenarios, 2 schedules x 3 seeds
    assert sorted(g["episode"].unique()) == [4, 8, 10]
    assert len(g) == 3 * 3 * 2 * 3
    # the same fixed scenarios for every run and evaluation
    kinds = g.groupby(["schedule", "seed", "episode"])["scenario"].apply(tuple)
    assert set(kinds) == {(0, 1, 2)}
    gs = summary["greedy"]
    assert gs["episode"] == 10 and gs["scenarios"] == 3
    last = g[g["episode"] == 10]
    for sched in ("ieg", "linear"):
        per_seed = last[last["schedule"] == sched].groupby("seed")["destination_reached"].mean()
        assert gs["schedules"][sched]["arrival"] == pytest.approx(per_seed.mean())
        ends = gs["schedules"][sched]["ends"]
        assert set(ends) <= set(END_LABELS) and sum(ends.values()) == pytest.approx(1.0)
    assert (out / "figures" / "greedy_evaluation.png").exists()
    assert "Greedy task outcomes" in (out / "summary.md").read_text()


def test_greedy_evaluation_is_deterministic_and_independent_of_the_run(run):
    out, _ = run
    from minerail.agents.qtable import load_qtable

    q, _ = load_qtable(out / "runs" / "ieg-seed1" / "q_table.npz")
    spec = greedy.GreedySpec.from_dict(json.loads((out / "manifest.json").read_text())["greedy"])
    again = greedy.evaluate(load_config("paper", SMALL).replace(
        **{"training.schedule": "ieg", "training.seed": 1}), q, spec, 10)
    saved = pd.read_parquet(out / "runs" / "ieg-seed1" / "greedy" / "e000010.parquet")
    pd.testing.assert_frame_equal(again, saved)


def test_greedy_options_are_checked_before_work(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path / "x"), "--quiet",
                 "--greedy-every", "-1"]) == 2
    assert "--greedy-every" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_scaled_windows_never_hold():
    assert paper_windows(500) == ((460, 500), (441, 500))
    assert paper_windows(200) == ((184, 200), (176, 200))
    assert not windows_scaled(500) and windows_scaled(200)
    comp = {"relative_difference": 0.3, "ci_low": 0.1, "ci_high": 0.5, "p_value": 0.002,
            "n_pairs": 10, "min_p_value": 0.002, "decision": "higher"}
    assert verdict(comp, 0.243, "reward").startswith("holds")
    assert not verdict(comp, 0.243, "reward", scaled=True).startswith("holds")
    assert "not a test of the paper's claim" in verdict(comp, 0.243, "reward", scaled=True)
    few = {**comp, "n_pairs": 4, "min_p_value": 0.125, "decision": "too few pairs"}
    assert verdict(few, 0.243, "reward").startswith("undecided")


def test_verdict_matches_interval_and_p_on_the_run(run):
    out, summary = run
    m = pd.read_parquet(out / "metrics.parquet")
    again = summarise(m, 10)
    for key in ("reward_ieg_vs_linear", "safety_ieg_vs_linear"):
        c = summary[key]
        assert c == again[key]
        assert c["n_pairs"] == 3 and c["min_p_value"] == pytest.approx(0.25)
        assert c["verdict"].startswith("undecided")  # 3 seeds cannot reach p < 0.05


def test_compare_refuses_different_episode_counts(run, tmp_path, capsys):
    out, _ = run
    short = tmp_path / "short"
    reproduce(load_config("paper", [*SMALL, "adhesion.mu0=0.3"]),
              ReproduceOptions(seeds=2, episodes=6, quiet=True, workers=1, greedy_every=0),
              short)
    assert main(["compare", str(out), str(short)]) == 2
    err = capsys.readouterr().err
    assert "10 episodes" in err and "6" in err and "--allow-different-episodes" in err
    assert main(["compare", str(out), str(short), "--allow-different-episodes"]) == 0
    text = capsys.readouterr().out
    assert "WARNING" in text and "different seeds" in text and "unpaired" in text
    assert "adhesion.mu0: 0.4 -> 0.3" in text


def test_export_writes_every_trace_numbers_as_numbers(run, tmp_path, monkeypatch, capsys):
    openpyxl = pytest.importorskip("openpyxl")
    out, _ = run
    from minerail.commands import export

    monkeypatch.setattr(export, "EXCEL_MAX_ROWS", 1000)  # force continuation sheets
    xlsx = tmp_path / "all.xlsx"
    assert main(["export", str(out), "--xlsx", str(xlsx)]) == 0
    assert "traces: " in capsys.readouterr().out
    traces = pd.read_parquet(out / "traces.parquet")
    wb = openpyxl.load_workbook(xlsx, read_only=True)
    names = [n for n in wb.sheetnames if n == "traces" or n.startswith("traces-")]
    assert len(names) == math.ceil(len(traces) / 999)
    rows = [r for n in names for r in wb[n].iter_rows(min_row=2, values_only=True)]
    assert len(rows) == len(traces)
    header = next(wb["traces"].iter_rows(max_row=1, values_only=True))
    got = pd.DataFrame(rows, columns=header)
    assert got["speed_mps"].map(type).eq(float).all()
    assert got["episode"].map(type).eq(int).all()
    np.testing.assert_allclose(got["speed_mps"].to_numpy(float), traces["speed_mps"])
    inf_gap = ~np.isfinite(traces["gap_m"].to_numpy())
    assert got["gap_m"].isna().to_numpy()[inf_gap].all()
    notes = list(wb["notes"].iter_rows(values_only=True))
    gap_inf = sum(r[2] for r in notes if r[0] in names and r[1] == "gap_m")
    assert gap_inf == int(np.isposinf(traces["gap_m"]).sum()) > 0


def test_report_html_is_rendered_with_captions_settings_and_caveats(run):
    out, _ = run
    html = (out / "report.html").read_text()
    body = html.split("<body>", 1)[1]
    assert "`" not in body and "**" not in body
    assert "<code>" in body and "<ul>" in body and "<th>setting</th>" in body
    for setting in ("alpha, gamma", "mu0", "smoothing", "episodes", "seeds", "reward reading",
                    "route"):
        assert f"<td>{setting}" in body
    assert "<figcaption>Fig. 9 (paper)" in body and "<figcaption>fig9</figcaption>" not in body
    assert "<h2>Caveats</h2>" in body and "<h2>Sensitivity</h2>" in body


def test_markdown_renderer_escapes_and_formats(tmp_path):
    html = markdown_to_html("# T\n\n- a `x<y` and **b**\n\n| h |\n|---|\n| *c* |\n", {}, "t")
    assert "<li>a <code>x&lt;y</code> and <strong>b</strong></li>" in html
    assert "<th>h</th>" in html and "<td><em>c</em></td>" in html


def test_animation_labels_every_end_of_the_task():
    for code, name in enumerate(END_LABELS):
        assert end_text(code) == name.replace("_", " ") == end_text(name)
    with pytest.raises(ConfigError, match="not one of the task's ends"):
        end_text("teleported")


def test_figure_bands_stay_inside_the_data(run):
    out, _ = run
    m = pd.read_parquet(out / "metrics.parquet")
    fig = figs.band_figure(m, "return", "r", "t")
    for coll in fig.axes[0].collections:  # the bands
        ys = np.concatenate([p.vertices[:, 1] for p in coll.get_paths()])
        assert ys.min() >= m["return"].min() - 1e-9 and ys.max() <= m["return"].max() + 1e-9


def test_sensitivity_small(run, tmp_path, capsys):
    out, _ = run
    sens = out / "sensitivity"
    argv = ["sensitivity", "--seeds", "2", "--episodes", "6", "--episode-counts", "4",
            "--smoothing", "off", "--readings", "default,not-a-preset", "--action-steps", "50",
            "--windows", "460-500,1-250", "--seed-blocks", "2", "--set", "mdp.run_time_s=10",
            "--quiet", "--out", str(sens)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "not-a-preset" in text and "skipped" in text
    res = json.loads((sens / "sensitivity.json").read_text())
    factors = [r["factor"] for r in res["rows"]]
    assert factors == ["base", "window", "window", "seeds", "seeds", "episodes", "smoothing",
                       "action_step"]
    for name in ("sensitivity.csv", "sensitivity.md", "sensitivity.png"):
        assert (sens / name).exists()
    base = res["rows"][0]
    lvl = pd.read_parquet(sens / "levels" / "base-base" / "metrics.parquet")
    rw = paper_windows(6)[0]
    means = figs.window_mean(lvl, "return", rw)
    a = means[means["schedule"] == "ieg"]["return"].mean()
    b = means[means["schedule"] == "linear"]["return"].mean()
    assert base["reward_rel"] == pytest.approx((a - b) / abs(b))
    assert res["rows"][5]["episodes"] == 4
    assert main(argv) == 0  # a second call reuses the levels
    assert main(["report", str(out)]) == 0
    assert "<td>action_step</td>" in (out / "report.html").read_text()
    assert main([*argv[:-2], "--windows", "9-3", "--out", str(tmp_path / "bad")]) == 2


def test_sensitivity_inside_a_matching_run_uses_it_as_the_base(run):
    out, _ = run
    from minerail.experiments.sensitivity import _same_run

    cfg = load_config("paper", SMALL)
    assert _same_run(out, cfg, ReproduceOptions(seeds=3, episodes=10))
    assert not _same_run(out, cfg, ReproduceOptions(seeds=2, episodes=10))
    assert not _same_run(out, cfg, ReproduceOptions(seeds=3, episodes=12))
    assert not _same_run(out, load_config("paper", [*SMALL, "adhesion.mu0=0.3"]),
                         ReproduceOptions(seeds=3, episodes=10))
