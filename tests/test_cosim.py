"""The FMU backend: validation against the model description, trajectory equality with the
built-in backend, unit conversion, the CLI, and one crash. The test FMUs are built here with
pythonfmu (tests/fmu_sources/); the fault matrix and training are in test_cosim_faults.py."""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

sys.path.insert(0, str(Path(__file__).parent / "fmu_sources"))
import testfmus  # noqa: E402

from minerail.cli import main  # noqa: E402
from minerail.config import load_config  # noqa: E402
from minerail.control.sim import TaskSim  # noqa: E402
from minerail.cosim.backend import BuiltinBackend, backend_from_config  # noqa: E402
from minerail.cosim.fmu import FMUBackend  # noqa: E402
from minerail.cosim.validate import plan_from_config  # noqa: E402
from minerail.errors import ConfigError  # noqa: E402
from minerail.physics.stepper import Locomotive  # noqa: E402


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("fmus")
    return {"loco": testfmus.locomotive(d), "faulty": testfmus.faulty(d), "dir": d}


def fmu_config(path, *overrides, preset="paper"):
    return load_config(preset, ['backend.kind="fmu"', f'backend.fmu_path="{path}"',
                                *overrides])


# --- the [backend] table and step sizes (no FMU runs) ---------------------------------------

def test_builtin_is_the_default_and_needs_no_fmpy():
    cfg = load_config("paper")
    assert cfg.backend.kind == "builtin"
    assert backend_from_config(cfg) is None
    assert isinstance(TaskSim(cfg).backend, BuiltinBackend)


def test_kind_and_path_are_checked():
    with pytest.raises(ConfigError, match="backend.kind = 'sim' is not allowed; choose one"):
        load_config("paper", ['backend.kind="sim"'])
    with pytest.raises(ConfigError, match="backend.fmu_path must name the FMU file"):
        load_config("paper", ['backend.kind="fmu"'])
    with pytest.raises(ConfigError, match="no such file"):
        fmu_config("/nonexistent/loco.fmu")
    with pytest.raises(ConfigError, match="unknown key backend.mapping.torque"):
        load_config("paper", ['backend.mapping.torque="x"'])


def test_not_a_zip_is_rejected(tmp_path):
    bad = tmp_path / "bad.fmu"
    bad.write_text("not an FMU")
    with pytest.raises(ConfigError, match="is not an FMU"):
        fmu_config(bad)


def test_control_step_must_be_a_whole_number_of_communication_steps(fmus):
    with pytest.raises(ConfigError, match=r"control step integrator.dt_control_s = 0.01 s is "
                       r"not an integer multiple of backend.communication_step_s = 0.003 s"):
        fmu_config(fmus["loco"], "backend.communication_step_s=0.003")
    with pytest.raises(ConfigError, match=r"communication_step_s = 0.0025 s is not an integer "
                       r"multiple of backend.fmu_step_s = 0.002 s"):
        fmu_config(fmus["loco"], "backend.communication_step_s=0.0025",
                   "backend.fmu_step_s=0.002")
    # the FMU's own DefaultExperiment stepSize (0.001 s) is checked when fmu_step_s is unset
    with pytest.raises(ConfigError, match="DefaultExperiment stepSize = 0.001"):
        fmu_config(fmus["loco"], "integrator.dt_control_s=0.0105",
                   "integrator.dt_physics_s=0.0015", "backend.communication_step_s=0.0105")
    plan = plan_from_config(fmu_config(fmus["loco"], "backend.communication_step_s=0.002"))
    assert plan.n_comm == 5 and plan.communication_step_s == 0.002


# --- validation of the model description against the mapping --------------------------------

def _mutated(fmus, name, edit=lambda t: t, drop=lambda n: False):
    return testfmus.mutate(fmus["loco"], fmus["dir"] / name, edit, drop)


def test_missing_variable_names_the_field_and_the_choices(fmus):
    with pytest.raises(ConfigError, match=r"backend.mapping.speed_output = 'speed': the FMU has "
                       r"no variable of that name; its output variables are: speed_mps"):
        fmu_config(fmus["loco"], 'backend.mapping.speed_output="speed"')
    with pytest.raises(ConfigError, match=r"backend.mapping.torque_inputs = 'T': .*torque_nm"):
        fmu_config(fmus["loco"], 'backend.mapping.torque_inputs=["torque_nm", "T"]')


def test_wrong_causality_is_rejected(fmus):
    with pytest.raises(ConfigError, match=r"torque_inputs = 'speed_mps' has causality "
                       r"'output'; allowed: input"):
        fmu_config(fmus["loco"], 'backend.mapping.torque_inputs=["speed_mps"]')
    with pytest.raises(ConfigError, match=r"position_output = 'torque_nm' has causality 'input'"):
        fmu_config(fmus["loco"], 'backend.mapping.position_output="torque_nm"')
    with pytest.raises(ConfigError, match=r"backend.parameters.position_m.*causality 'output'"):
        fmu_config(fmus["loco"], "backend.parameters.position_m=1.0")
    local = _mutated(fmus, "local.fmu", lambda t: testfmus.retag(
        t, "speed_mps", 'causality="output"', 'causality="local"'))
    with pytest.raises(ConfigError, match="speed_output = 'speed_mps' has causality 'local'"):
        fmu_config(local)


def test_unit_mismatch_and_unknown_units_are_rejected(fmus):
    wrong = _mutated(fmus, "wrong_unit.fmu", lambda t: testfmus.retag(
        t, "torque_nm", 'unit="N.m"', 'unit="m/s"'))
    with pytest.raises(ConfigError, match=r"variable 'torque_nm' has unit 'm/s', which does not "
                       r"match its role; allowed units: N.m"):
        fmu_config(wrong)
    undefined = _mutated(fmus, "undefined_unit.fmu", lambda t: testfmus.retag(
        t, "position_m", 'unit="m"', 'unit="furlong"'))
    with pytest.raises(ConfigError, match=r"invalid modelDescription.xml .*The unit \"furlong\" "
                       r"of variable \"position_m\" .*is not defined"):
        fmu_config(undefined)
    odd = _mutated(fmus, "odd_unit.fmu", lambda t: testfmus.retag(
        t.replace("</UnitDefinitions>", '<Unit name="furlong"><BaseUnit m="1" s="1"/></Unit>'
                  "</UnitDefinitions>"), "position_m", 'unit="m"', 'unit="furlong"'))
    with pytest.raises(ConfigError, match=r"'position_m' has unit 'furlong', which does not "
                       r"match its role; allowed units: m, mm, cm, km"):
        fmu_config(odd)
    assert plan_from_config(fmu_config(odd, "backend.check_units=false")).position.factor == 1.0


def test_known_units_are_converted(fmus):
    units = ('<Unit name="km/h"><BaseUnit m="1" s="-1" factor="0.2777777777777778"/></Unit>'
             '<Unit name="kN.m"><BaseUnit kg="1" m="2" s="-2" factor="1000"/></Unit>')
    kmh = _mutated(fmus, "kmh.fmu", lambda t: testfmus.retag(testfmus.retag(
        t.replace("</UnitDefinitions>", units + "</UnitDefinitions>"), "speed_mps",
        'unit="m/s"', 'unit="km/h"'), "torque_nm", 'unit="N.m"', 'unit="kN.m"'))
    plan = plan_from_config(fmu_config(kmh))
    assert plan.speed.factor == pytest.approx(1 / 3.6)
    assert plan.torque[0].factor == 1000.0
    cfg = fmu_config(kmh)
    loco = Locomotive.from_config(cfg, 0.4)
    with FMUBackend.from_config(cfg) as fmu:
        fmu.reset(0.0, 0.0, 0.4)
        t, x, v, ok = fmu.step(200.0, 0.0)
    ref = loco.step(0.2)  # the FMU received 200 N.m as 0.2 "kN.m": torque / 1000
    assert ok and x == ref.position_m and v == pytest.approx(ref.speed_mps / 3.6, rel=1e-12)


def test_fmi_version_and_co_simulation_are_required(fmus):
    v1 = _mutated(fmus, "v1.fmu", lambda t: t.replace('fmiVersion="2.0"', 'fmiVersion="1.0"'))
    with pytest.raises(ConfigError, match="FMI 1.0|invalid modelDescription"):
        fmu_config(v1)
    me = _mutated(fmus, "me.fmu", lambda t: re.sub(
        r"<CoSimulation [^>]*/>", '<ModelExchange modelIdentifier="MinerailLocomotive"/>', t))
    with pytest.raises(ConfigError, match="supports Model Exchange only"):
        fmu_config(me)
    garbage = _mutated(fmus, "garbage.fmu", lambda t: t[: len(t) // 2])
    with pytest.raises(ConfigError, match="invalid modelDescription.xml"):
        fmu_config(garbage)


def test_missing_platform_binary_is_named(fmus):
    nobin = _mutated(fmus, "nobin.fmu", drop=lambda n: n.startswith("binaries/linux64"))
    with pytest.raises(ConfigError, match=r"has no binary for this platform .*binaries for: "
                       r"win64"):
        fmu_config(nobin)


def test_parameters_and_start_values_are_type_checked(fmus):
    with pytest.raises(ConfigError, match=r"backend.parameters.mu0 = 'dry': variable 'mu0' is "
                       r"of type Real; give a number"):
        fmu_config(fmus["loco"], 'backend.parameters.mu0="dry"')
    with pytest.raises(ConfigError, match=r"backend.parameters.fault = 1.5: .*Integer; give a "
                       r"whole number"):
        fmu_config(fmus["faulty"], "backend.parameters.fault=1.5")
    with pytest.raises(ConfigError, match="backend.parameters.nope = 'nope'"):
        fmu_config(fmus["loco"], "backend.parameters.nope=1")
    plan = plan_from_config(fmu_config(fmus["faulty"], "backend.parameters.fault=0",
                                       'backend.parameters.counter_file=""'))
    assert [(v.name, value) for v, value in plan.settings] == [("fault", 0), ("counter_file", "")]


def test_initial_state_needs_a_mapping(fmus):
    with pytest.raises(ConfigError, match=r"mdp.initial_speed_mps = 1 needs "
                       r"backend.mapping.speed_start"):
        fmu_config(fmus["loco"], "mdp.initial_speed_mps=1.0", 'backend.mapping.speed_start=""')
    with pytest.raises(ConfigError, match=r"mdp.initial_position_m = 2 needs "
                       r"backend.mapping.position_start: the FMU variable that sets it"):
        fmu_config(fmus["loco"], "mdp.initial_position_m=2.0", "mdp.initial_speed_mps=1.0",
                   'backend.mapping.position_start=""', 'backend.mapping.speed_start=""')
    # the FMU is checked first: a missing file is the error reported, as it always was
    with pytest.raises(ConfigError, match="no such file"):
        fmu_config("/nonexistent/loco.fmu", "mdp.initial_speed_mps=1.0",
                   'backend.mapping.speed_start=""')
    # the built-in physics starts anywhere
    assert load_config("paper", ["mdp.initial_speed_mps=1.0",
                                 'backend.mapping.speed_start=""']).mdp.initial_speed_mps == 1.0


def _setup_view(cfg, members):
    """A stand-in holding only ``members`` of ``cfg``: what a lower layer's Protocol declares."""
    from types import SimpleNamespace

    return SimpleNamespace(**{name: getattr(cfg, name) for name in members})


PHYSICS = ("name", "vehicle", "consist", "adhesion", "integrator", "track")


def test_the_cosim_layer_reads_only_its_setup(fmus):
    """The co-simulation reads the physics' tables and [backend] (cosim.setup.CosimSetup), never
    the control task's: a stand-in without [mdp] gives the same plan and the same export."""
    import json

    from minerail.cosim.export import physics_mapping
    from minerail.cosim.setup import CosimSetup
    from minerail.cosim.validate import check_backend

    assert set(PHYSICS) | {"backend"} == {n for k in CosimSetup.__mro__
                                          if k.__module__.startswith("minerail.")
                                          for n in vars(k) if not n.startswith("_")}
    cfg = fmu_config(fmus["loco"], "backend.communication_step_s=0.002")
    view = _setup_view(cfg, (*PHYSICS, "backend"))
    assert plan_from_config(view).to_json() == plan_from_config(cfg).to_json()
    check_backend(view)
    for preset in ("paper", "wet"):
        full = load_config(preset)
        assert json.dumps(physics_mapping(_setup_view(full, PHYSICS))) == \
            json.dumps(physics_mapping(full))
    assert backend_from_config(_setup_view(load_config("paper"), ("backend",))) is None


# --- running the FMU -------------------------------------------------------------------------

def _rollout(sim, seed, n_steps):
    """A noisy speed controller; returns (x, v, reward, end) per step."""
    rng = np.random.default_rng(seed)
    sim.reset(np.random.default_rng(seed), scenario="none")
    rows = []
    for _ in range(n_steps):
        target = 2.0 if sim.position_m < 40.0 else 1.2  # the curve starts at 50 m
        torque = float(np.clip(400.0 * (target - sim.speed_mps) + rng.normal(0, 40), -300, 300))
        _, reward, end, _ = sim.step(round(torque))
        rows.append((sim.position_m, sim.speed_mps, reward, end))
        if end:
            break
    return np.array(rows)


@pytest.mark.parametrize("comm", [None, 0.001])
def test_fmu_reproduces_the_builtin_trajectory(fmus, comm):
    extra = [] if comm is None else [f"backend.communication_step_s={comm}",
                                     "backend.fmu_step_s=0.001"]
    cfg = fmu_config(fmus["loco"], *extra)
    builtin = TaskSim(cfg, mu0=0.3)
    with FMUBackend.from_config(cfg) as backend:
        external = TaskSim(cfg, mu0=0.3, backend=backend)
        a = _rollout(builtin, 3, 5000)
        b = _rollout(external, 3, 5000)
        assert backend.stats["sim_errors"] == 0 and backend.stats["steps"] == len(b)
    assert len(a) == len(b) == 5000
    assert a[-1, 0] > 55.0  # straight track, then into the curve
    np.testing.assert_allclose(b[:, :2], a[:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(b[:, 2], a[:, 2], rtol=0, atol=1e-9)
    assert (b[:, 3] == a[:, 3]).all()


def test_fmu_equals_the_python_stepper(fmus):
    """The FMU calls the same compiled step: equal to rounding (bit for bit when both
    processes run the same compiled code; 1e-12 allows a recompilation in between)."""
    cfg = fmu_config(fmus["loco"])
    loco = Locomotive.from_config(cfg, 0.2)
    loco.reset(1.0, 0.5)
    torques = np.random.default_rng(7).uniform(-300, 300, 500)
    with FMUBackend.from_config(cfg) as fmu:
        fmu.reset(1.0, 0.5, 0.2)
        for k, tq in enumerate(torques):
            s = loco.step(tq, 50.0 if k % 7 == 0 else 0.0)
            t, x, v, ok = fmu.step(tq, 50.0 if k % 7 == 0 else 0.0)
            assert ok
            assert x == pytest.approx(s.position_m, rel=0, abs=1e-12)
            assert v == pytest.approx(s.speed_mps, rel=0, abs=1e-12)
            assert t == pytest.approx(s.time_s, abs=1e-9)


def test_other_outputs_are_recorded(fmus):
    cfg = fmu_config(fmus["loco"], 'backend.mapping.others={omega1="omega1_radps", '
                     'power="traction_power_w"}')
    with FMUBackend.from_config(cfg) as fmu:
        fmu.reset(0.0, 0.0, 0.4)
        fmu.step(100.0, 0.0)
        out = fmu.last_outputs
    assert set(out) == {"omega1", "power"} and out["omega1"] > 0 and out["power"] > 0


def test_a_crash_ends_the_episode_as_sim_error_and_the_next_episode_runs(fmus):
    cfg = fmu_config(fmus["faulty"], "backend.parameters.fault=4",  # os._exit(3)
                     "backend.parameters.fault_step_min=3", "backend.parameters.fault_step_max=3")
    with FMUBackend.from_config(cfg) as backend:
        sim = TaskSim(cfg, mu0=0.4, backend=backend)
        for _ in range(2):
            sim.reset(np.random.default_rng(0))
            ends = [sim.step(100.0)[2] for _ in range(3)]
            assert ends[:2] == [0, 0] and sim.end_name(ends[2]) == "sim_error"
            pid = backend.worker_pid
            assert pid is None  # the dead worker is gone; a new one starts at the next reset
        assert backend.stats["crashes"] == 2 and backend.stats["restarts"] == 1
        assert "exit code 3" in backend.last_error


def test_close_leaves_no_process_behind(fmus):
    backend = FMUBackend.from_config(fmu_config(fmus["loco"]))
    backend.reset(0.0, 0.0, 0.4)
    pid = backend.worker_pid
    os.kill(pid, 0)  # alive
    workdir = backend.workdir
    backend.close()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    assert not os.path.exists(workdir)


# --- the CLI ---------------------------------------------------------------------------------

def test_cli_export_then_check(tmp_path, capsys):
    path = tmp_path / "cli.fmu"
    assert main(["fmu", "export", str(path), "--config", "curve"]) == 0
    assert "wrote" in capsys.readouterr().out and path.exists()
    assert main(["fmu", "check", str(path), "--config", "curve", "--torque", "100"]) == 0
    out = capsys.readouterr().out
    assert "FMI 2.0 co-simulation" in out and "torque input" in out and out.endswith("OK\n")
    assert main(["fmu", "check", str(path), "--json", "--steps", "3"]) == 0
    import json

    result = json.loads(capsys.readouterr().out)
    assert result["ok"] and len(result["steps"]) == 3 and result["steps"][-1]["time_s"] == 0.03


def test_cli_check_reports_errors(fmus, capsys):
    assert main(["fmu", "check", str(fmus["loco"]), "--set",
                 'backend.mapping.speed_output="v"']) == 2
    assert "backend.mapping.speed_output = 'v'" in capsys.readouterr().err
    assert main(["fmu", "check", str(fmus["faulty"]), "--set", "backend.parameters.fault=5",
                 "--set", "backend.parameters.fault_step_min=1"]) == 1
    out = capsys.readouterr().out
    assert "died (signal 9)" in out and out.endswith("FAILED\n")


# --- FMI 3.0 ---------------------------------------------------------------------------------

def test_fmi3_fmu_with_its_own_names_reproduces_the_stepper(tmp_path):
    pytest.importorskip("pythonfmu3")
    import json

    from pythonfmu3.builder import FmuBuilder

    from minerail.cosim.export import physics_mapping

    (tmp_path / "minerail_physics.json").write_text(
        json.dumps(physics_mapping(load_config("paper"))))
    path = FmuBuilder.build_FMU(testfmus.HERE / "locomotive_fmi3.py", dest=tmp_path / "out",
                                project_files=[tmp_path / "minerail_physics.json"])
    mapping = ['backend.mapping.torque_inputs=["tau"]', "backend.mapping.brake_inputs=[]",
               'backend.mapping.position_output="x"', 'backend.mapping.speed_output="v"',
               'backend.mapping.mu0_parameter="mu"', 'backend.mapping.position_start="x0"',
               'backend.mapping.speed_start="v0"', 'backend.mapping.fmu_step_parameter="h_phys"',
               "backend.fmu_step_s=0.001", "backend.communication_step_s=0.005"]
    with pytest.raises(ConfigError, match=r"torque_inputs = 'torque_nm': .*input variables "
                       r"are: tau"):
        fmu_config(path)
    cfg = fmu_config(path, *mapping)
    with FMUBackend.from_config(cfg) as fmu:
        assert fmu.plan.fmi_version == "3.0" and fmu.plan.n_comm == 2
        for x0, v0, mu0 in [(2.0, 0.3, 0.3), (0.0, 0.0, 0.2)]:
            loco = Locomotive.from_config(cfg, mu0)
            loco.reset(x0, v0)
            fmu.reset(x0, v0, mu0)  # the second reset goes through fmi3Reset
            for _ in range(200):
                t, x, v, ok = fmu.step(150.0, 0.0)
                s = loco.step(150.0)
                assert ok, fmu.last_error
                assert x == pytest.approx(s.position_m, abs=1e-12)
                assert v == pytest.approx(s.speed_mps, abs=1e-12)
            assert t == pytest.approx(2.0)
        assert fmu.stats["worker_starts"] == 1 and fmu.stats["sim_errors"] == 0
