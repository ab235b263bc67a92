"""Deep RL through Stable-Baselines3 (skipped without the 'deep' extra). Training is tiny."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

from stable_baselines3.common.env_checker import check_env  # noqa: E402

from minerail.agents import sb3 as deep  # noqa: E402
from minerail.analysis.metrics import COLUMN_NAMES  # noqa: E402
from minerail.cli import main as cli  # noqa: E402
from minerail.config import load_config  # noqa: E402
from minerail.errors import ConfigError  # noqa: E402


@pytest.mark.parametrize("algo", deep.ALGOS)
def test_sb3_env_checker_passes(algo):
    env = deep.make_env(load_config("paper"), algo)
    check_env(env, warn=True, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs.min() >= -1.0 and obs.max() <= 1.0


def test_sb3_checker_on_the_plain_continuous_mode():
    import minerail.envs as menvs

    check_env(menvs.make("paper", observation="continuous", action="continuous"), warn=True,
              skip_render_check=True)


def test_action_repeat_sums_rewards_and_stops_at_the_end():
    import minerail.envs as menvs

    base = menvs.make("paper", observation="continuous", action="continuous")
    rep = deep.ActionRepeat(menvs.make("paper", observation="continuous",
                                       action="continuous"), 5)
    base.reset(seed=3)
    rep.reset(seed=3)
    a = np.array([0.5], np.float32)
    total = sum(base.step(a)[1] for _ in range(5))
    _, r, _, _, info = rep.step(a)
    assert r == pytest.approx(total)
    assert info["time_s"] == pytest.approx(0.05)


@pytest.mark.slow
@pytest.mark.parametrize("algo", deep.ALGOS)
def test_tiny_training_saves_and_evaluates(algo, tmp_path):
    cfg = load_config("paper")
    res = deep.train_sb3(cfg, algo, seed=1, out_dir=tmp_path / algo, timesteps=300,
                         quiet=True, eval_episodes=2)
    run = tmp_path / algo
    assert (run / "model.zip").exists() and res["files"]["model"].endswith("model.zip")
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["algo"] == algo and manifest["timesteps"] == 300
    model, _ = deep.load_agent(run)
    assert type(model).__name__ == algo.upper()
    rngs = [np.random.default_rng(s) for s in (5, 6)]
    rows = deep.evaluate_batch(run, cfg, rngs, "standing", 0.3)
    assert len(rows) == 2
    for row, shield in rows:
        assert shield is None
        assert set(COLUMN_NAMES) <= set(row)
        assert row["mu0"] == 0.3 and row["steps"] > 0
    # the same scenarios and weights give the same episodes
    again = deep.evaluate_batch(run, cfg, [np.random.default_rng(s) for s in (5, 6)],
                                "standing", 0.3)
    assert [r for r, _ in rows] == [r for r, _ in again]


@pytest.mark.slow
def test_same_seed_same_weights(tmp_path):
    import torch

    cfg = load_config("paper")
    for name in ("a", "b"):
        deep.train_sb3(cfg, "ppo", seed=4, out_dir=tmp_path / name, timesteps=256, quiet=True,
                       eval_episodes=1)
    ma, _ = deep.load_agent(tmp_path / "a")
    mb, _ = deep.load_agent(tmp_path / "b")
    for pa, pb in zip(ma.policy.parameters(), mb.policy.parameters(), strict=True):
        assert torch.equal(pa, pb)


@pytest.mark.slow
def test_cli_dispatch(tmp_path):
    out = tmp_path / "ppo"
    assert cli(["train", "--algo", "ppo", "--timesteps", "128", "--out", str(out),
                "--quiet"]) == 0
    assert (out / "model.zip").exists()
    assert cli(["train", "--algo", "ppo", "--timesteps", "128", "--out", str(out),
                "--quiet"]) == 2  # refuses to overwrite a run


def test_bad_input(tmp_path):
    cfg = load_config("paper")
    with pytest.raises(ConfigError, match="algo"):
        deep.make_env(cfg, "a2c")
    with pytest.raises(ConfigError, match="timesteps"):
        deep.train_sb3(cfg, "ppo", out_dir=tmp_path / "x", timesteps=0)
    with pytest.raises(ConfigError, match="not a deep RL run"):
        deep.load_agent(tmp_path)


class _Payload:
    """Unpickling this touches a marker file: stands in for a crafted model's code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        import pathlib

        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def _rewrite_zip(src, dst, member, data: bytes):
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            zout.writestr(info, data if info.filename == member else zin.read(info.filename))


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sb3") / "ppo"
    deep.train_sb3(load_config("paper"), "ppo", seed=2, out_dir=out, timesteps=128, quiet=True,
                   eval_episodes=1)
    return out


def test_weights_only_load_equals_sb3s_own_load_of_our_file(ppo_run):
    import torch
    from stable_baselines3 import PPO

    manifest = json.loads((ppo_run / "manifest.json").read_text())
    assert set(manifest["file_records"]) == {"model.zip"}
    ours, _ = deep.load_agent(ppo_run)
    theirs = PPO.load(ppo_run / "model.zip", device="cpu")
    for k, v in theirs.policy.state_dict().items():
        assert torch.equal(v, ours.policy.state_dict()[k]), k
    obs = np.zeros((3, *ours.observation_space.shape), dtype=np.float32)
    assert np.array_equal(ours.predict(obs, deterministic=True)[0],
                          theirs.predict(obs, deterministic=True)[0])


def test_a_crafted_model_zip_never_runs_its_code(ppo_run, tmp_path):
    import base64
    import pickle
    import shutil

    from stable_baselines3 import PPO

    marker = tmp_path / "payload-ran"
    crafted = tmp_path / "crafted"
    shutil.copytree(ppo_run, crafted)
    zpath = crafted / "model.zip"
    import zipfile

    with zipfile.ZipFile(ppo_run / "model.zip") as zf:
        data = json.loads(zf.read("data"))
    data["policy_class"] = {":type:": "<class 'type'>",
                            ":serialized:": base64.b64encode(pickle.dumps(_Payload(marker)))
                            .decode()}
    _rewrite_zip(ppo_run / "model.zip", zpath, "data", json.dumps(data).encode())
    # the vector is real: SB3's own load runs the payload
    try:
        PPO.load(zpath, device="cpu")
    except Exception:  # noqa: BLE001 - it may fail after running the payload
        pass
    assert marker.exists()
    marker.unlink()
    # minerail refuses it by hash ...
    with pytest.raises(ConfigError, match="SHA-256"):
        deep.load_agent(crafted)
    # ... and, in a folder whose manifest does not vouch for it, loads the weights alone
    manifest = json.loads((crafted / "manifest.json").read_text())
    manifest.pop("file_records")
    (crafted / "manifest.json").write_text(json.dumps(manifest))
    model, _ = deep.load_agent(crafted)
    assert not marker.exists()
    # a policy.pth that is a pickle with code is refused, its code not run
    _rewrite_zip(ppo_run / "model.zip", zpath, "policy.pth", pickle.dumps(_Payload(marker)))
    with pytest.raises(ConfigError, match="policy.pth"):
        deep.load_agent(crafted)
    assert not marker.exists()
    code = cli(["evaluate", "--matrix", "--sb3", str(crafted), "--out", str(tmp_path / "m")])
    assert code == 2 and not marker.exists()


def test_a_damaged_sb3_manifest_is_one_clear_error(ppo_run, tmp_path):
    import shutil

    crafted = tmp_path / "bad"
    shutil.copytree(ppo_run, crafted)
    (crafted / "manifest.json").write_text('{"kind": "minerail-sb3", "algo": "evil"}')
    with pytest.raises(ConfigError, match="Stable-Baselines3 run"):
        deep.load_agent(crafted)
    (crafted / "manifest.json").write_text("[1, 2")
    with pytest.raises(ConfigError, match="damaged"):
        deep.load_agent(crafted)
