"""``minerail simulate`` as a user drives it: results, outputs, and bad input (exit 2, one line,
no traceback, before any work, nothing overwritten)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from minerail.cli import main
from minerail.physics.params import GRAVITY_MPS2, VehicleParams

REQUIRED = ("final_time_s", "final_position_m", "final_speed_mps", "max_speed_mps",
            "min_speed_mps", "stop_time_s", "stop_position_m", "spin", "slide", "reversed",
            "traction_energy_j")


def _json(capsys, *argv) -> dict:
    assert main(["simulate", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_summary_has_the_required_keys(capsys):
    s = _json(capsys, "--torque", "200", "--duration", "5")
    for key in REQUIRED:
        assert key in s, key
    assert s["final_time_s"] == pytest.approx(5.0)
    assert isinstance(s["spin"], bool) and isinstance(s["reversed"], bool)
    assert s["stop_time_s"] is None and s["traction_energy_j"] > 0


def test_braking_run_stops_where_v2_over_2a_says(capsys):
    v = VehicleParams()
    # the closed form of a constant braking torque: the ideal torque source (paper-ideal)
    s = _json(capsys, "--config", "paper-ideal", "--track", "straight", "--initial-speed", "2.5",
              "--torque", "-150", "--duration", "5", "--set", "vehicle.davis_b_spm=0")
    m_eff = v.mass_kg + 2 * v.wheelset_inertia_kgm2 / v.wheel_radius_m**2
    a = (2 * 150 / v.wheel_radius_m + v.mass_kg * GRAVITY_MPS2 * v.davis_a) / m_eff
    assert s["stop_position_m"] == pytest.approx(2.5**2 / (2 * a), rel=1e-3)
    assert s["stop_time_s"] == pytest.approx(2.5 / a, abs=2e-3)
    assert s["reversed"] is True  # the motor torque is held after the stop (no --speed-hold)


def test_speed_hold_cuts_at_the_limit_and_at_standstill(capsys):
    s = _json(capsys, "--config", "paper-ideal", "--track", "straight", "--torque", "200",
              "--duration", "20", "--speed-hold")
    assert s["max_speed_mps"] == pytest.approx(2.83, abs=0.02)
    assert s["limit_time_s"] == pytest.approx(2.32, abs=0.02)
    s = _json(capsys, "--track", "straight", "--torque", "-150", "--initial-speed", "2.83",
              "--duration", "10", "--speed-hold")
    assert s["stop_time_s"] is not None and s["min_speed_mps"] > -0.05


def test_spin_and_slide_are_reported(capsys):
    s = _json(capsys, "--track", "straight", "--torque", "388", "--mu0", "0.2", "--duration",
              "3")
    assert s["spin"] is True and s["slide"] is False
    s = _json(capsys, "--track", "straight", "--torque", "-388", "--mu0", "0.2",
              "--initial-speed", "2.83", "--duration", "3")
    assert s["slide"] is True


def test_hydraulic_brake_never_reverses(capsys):
    s = _json(capsys, "--torque", "0", "--brake", "400", "--initial-speed", "2", "--duration",
              "10")
    assert s["stop_time_s"] is not None
    assert s["reversed"] is False and s["min_speed_mps"] >= -1e-4
    assert s["brake_loss_j"] > 0


def test_torque_csv_linear_and_step(tmp_path, capsys):
    csv = tmp_path / "profile.csv"
    csv.write_text("time,torque\n0,0\n2,200\n")
    lin = _json(capsys, "--torque-csv", str(csv), "--duration", "4", "--track", "straight")
    step = _json(capsys, "--torque-csv", str(csv), "--duration", "4", "--track", "straight",
                 "--torque-interp", "step")
    const = _json(capsys, "--torque", "0", "--duration", "4", "--track", "straight")
    # step: 0 N m until 2 s, then 200: less work than the linear ramp's 0..200..200
    assert 0 < step["final_position_m"] < lin["final_position_m"]
    assert const["final_position_m"] == 0.0


def test_trace_outputs_csv_parquet_and_plot(tmp_path, capsys):
    for suffix in (".csv", ".parquet"):
        out = tmp_path / f"trace{suffix}"
        plot = tmp_path / f"trace{suffix}.png"
        assert main(["simulate", "--torque", "150", "--duration", "2", "--out", str(out),
                     "--plot", str(plot), "--quiet"]) == 0
        frame = pd.read_csv(out) if suffix == ".csv" else pd.read_parquet(out)
        assert len(frame) == 201
        assert {"time_s", "speed_mps", "creep1", "wheel1_speed_mps", "torque_nm"} <= set(frame)
        assert frame["time_s"].iloc[-1] == pytest.approx(2.0)
        assert np.all(frame["torque_nm"].iloc[1:] == 150.0)
        assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    capsys.readouterr()


def test_every_thins_the_trace(tmp_path):
    out = tmp_path / "t.csv"
    assert main(["simulate", "--torque", "50", "--duration", "1", "--every", "10", "--out",
                 str(out), "--quiet"]) == 0
    assert len(pd.read_csv(out)) == 11


BAD = [
    (["--duration", "-1"], "--duration"),
    (["--duration", "0"], "--duration"),
    (["--torque-csv", "missing.csv"], "does not exist"),
    (["--mu0", "1.5"], "--mu0"),
    (["--mu0", "0.001"], "--mu0"),
    (["--out", "trace.xlsx"], "unknown suffix"),
    (["--plot", "plot.jpg"], ".png"),
    (["--torque", "1000"], "--torque"),
    (["--brake", "-1"], "--brake"),
    (["--dt-physics", "0.003"], "multiple"),
    (["--dt-physics", "0"], "--dt-physics"),
    (["--initial-speed", "nan"], "--initial-speed"),
    (["--track", "no-such-preset"], "--track"),
    (["--set", "vehicle.mass_kg=-5"], "vehicle.mass_kg"),
    (["--set", "vehicle.no_such_key=1"], "no_such_key"),
    (["--every", "0"], "--every"),
    (["--torque", "1", "--torque-csv", "x.csv"], "not allowed with"),
]


@pytest.mark.parametrize("argv,needle", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        code = main(["simulate", *argv])
        raise SystemExit(code)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("minerail: error:")
    assert needle in err
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # nothing written


def _bad_files(tmp_path):
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("time,torque\n0,100\n1,abc\n")
    no_header = tmp_path / "noheader.csv"
    no_header.write_text("0,100\n1,100\n")
    backwards = tmp_path / "backwards.csv"
    backwards.write_text("time,torque\n0,100\n2,100\n1,50\n")
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("[track\nname = 'x'\n")
    bad_track = tmp_path / "badtrack.toml"
    bad_track.write_text("[track]\n[[track.sections]]\nlength_m = -5.0\n")
    tight = tmp_path / "tight.toml"
    tight.write_text("[track]\n[[track.sections]]\nlength_m = 50.0\nradius_m = 2.0\n")
    return [(["--torque-csv", str(bad_csv)], "line 3"),
            (["--torque-csv", str(no_header)], "header"),
            (["--torque-csv", str(backwards)], "must not decrease"),
            (["--track", str(bad_toml)], "not valid TOML"),
            (["--track", str(bad_track)], "length_m"),
            (["--track", str(tight)], "radius_m")]


def test_bad_files_exit_2_and_nothing_is_overwritten(tmp_path, capsys):
    out = tmp_path / "keep.csv"
    out.write_text("precious\n")
    for argv, needle in _bad_files(tmp_path):
        code = main(["simulate", *argv, "--out", str(out)])
        err = capsys.readouterr().err.strip()
        assert code == 2, argv
        assert len(err.splitlines()) == 1 and needle in err, err
        assert out.read_text() == "precious\n"


def test_bad_input_through_the_installed_entry_point_has_no_traceback(tmp_path):
    res = subprocess.run([sys.executable, "-m", "minerail.cli", "simulate", "--duration", "-5",
                          "--out", str(tmp_path / "x.csv")], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "minerail: error: --duration = -5 is out of range; allowed (0, 86400]."]
    assert "Traceback" not in res.stderr and res.stdout == ""
    assert not (tmp_path / "x.csv").exists()


def test_issue_12_open_loop_targets(capsys):
    # the realistic vehicle (default): the commands of issue 12's targets
    s = _json(capsys, "--torque", "388", "--mu0", "0.2", "--duration", "20")
    assert s["max_speed_mps"] <= 2.9 and s["max_wheel_speed_mps"] < 3.1
    assert s["wheel_overspeed_s"] < 1.5
    s = _json(capsys, "--torque", "-388", "--duration", "20", "--initial-speed", "2.83")
    assert s["stop_time_s"] is not None and s["min_speed_mps"] >= -0.05
    assert abs(s["energy_balance_residual_j"]) < 1e-6
    s = _json(capsys, "--config", "paper-ideal", "--torque", "-388", "--duration", "20",
              "--initial-speed", "2.83")
    assert s["reversed"] is True and s["min_speed_mps"] < -1.0
    s = _json(capsys, "--torque", "-300", "--duration", "10", "--initial-speed", "2.83")
    assert 1.9 <= s["stop_position_m"] <= 2.8
    s = _json(capsys, "--torque", "300", "--duration", "5")
    assert 1.5 <= s["limit_time_s"] <= 2.2


def test_reverser_drives_backwards_at_the_shunting_speed(capsys):
    s = _json(capsys, "--reverser", "reverse", "--torque", "-300", "--duration", "15",
              "--initial-position", "100")
    assert -1.01 <= s["min_speed_mps"] < -0.9 and s["max_speed_mps"] <= 0.0
    assert main(["simulate", "--reverser", "reverse", "--initial-speed", "1", "--json"]) == 2
