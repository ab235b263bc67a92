"""The golden file: every preset's outputs must stay what they were on commit ba33e06.

``tests/golden/capture.py`` computes the outputs through the command line and a few public
functions (see its docstring for what is covered and which fields are dropped as volatile);
``tests/golden/golden.json`` holds them as captured on ba33e06. A refactor must leave every entry
identical. Do not rewrite golden.json to make this pass: a difference is a changed number.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("minerail_golden_capture",
                                               HERE / "golden" / "capture.py")
capture = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(capture)

pytestmark = pytest.mark.golden

# torch's kernels (and so the SB3 weights) may differ between torch builds and CPUs; those
# entries are compared only under the torch and SB3 versions the golden file was captured with
SB3_KEY = "default_extras/sb3"
SB3_LIBS = ("torch", "stable-baselines3")


def _golden() -> dict:
    return json.loads(capture.GOLDEN.read_text())


def _comparable(golden: dict, now: dict) -> tuple[dict, dict, str]:
    env = golden.pop("environment", {})
    here = capture.environment()
    note = ""
    sb3_now = now.get("default_extras", {}).get("sb3", {})
    if "skipped" in sb3_now or any(env.get(k) != here.get(k) for k in SB3_LIBS):
        note = (f"SB3 entries not compared (golden: {[env.get(k) for k in SB3_LIBS]}, "
                f"here: {[here.get(k) for k in SB3_LIBS]})")
        for d in (golden, now):
            d.get("default_extras", {}).pop("sb3", None)
    return golden, now, note


@pytest.fixture(scope="module")
def captured() -> dict:
    return capture.capture()


def test_golden_file_covers_every_preset():
    golden = _golden()
    assert sorted(golden["presets"]) == capture.presets()
    for name, entry in golden["presets"].items():
        assert set(entry) >= {"config", "simulate", "t_min", "train_fused", "train_gym"}, name
    assert golden["format"] == capture.FORMAT


def test_outputs_match_the_golden_file(captured):
    golden, now, note = _comparable(_golden(), json.loads(json.dumps(captured)))
    diffs = capture.differences(golden, now)
    if diffs:
        keys = "\n".join(f"  {k}" for k, _, _ in diffs[:200])
        pytest.fail(f"{capture.report(diffs, limit=20)}\n\nall differing keys "
                    f"({len(diffs)}):\n{keys}\n{note}", pytrace=False)


def test_comparison_reports_a_changed_number(captured):
    # the check itself can fail: one float changed in the last place is reported with its key
    golden = json.loads(json.dumps(captured))
    sim = golden["presets"]["paper"]["simulate"]["json"]
    sim["final_position_m"] = math.nextafter(sim["final_position_m"], math.inf)
    diffs = capture.differences(golden, captured)
    assert [d[0] for d in diffs] == ["presets/paper/simulate/json/final_position_m"]
    assert "final_position_m" in capture.report(diffs)
