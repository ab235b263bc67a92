"""The schematic rgb_array frame: shape, the drawn elements, and that it follows the state."""

import numpy as np
import pytest

from minerail.envs import render as rd
from minerail.envs.mine_loco import MineLocoEnv


def _count(frame, colour, tol=10):
    return int((np.abs(frame.astype(int) - np.array(colour)).max(axis=2) <= tol).sum())


@pytest.fixture()
def env():
    e = MineLocoEnv(config="standing", render_mode="rgb_array")
    e.reset(seed=0, options={"scenario": {"standing_pos_min_m": 60.0,
                                          "standing_pos_max_m": 60.0}})
    return e


def test_frame_shape_and_elements(env):
    f = env.render()
    assert f.shape == (rd.HEIGHT, rd.WIDTH, 3) and f.dtype == np.uint8
    assert _count(f, rd.CURVE) > 200  # the curve section (plan and profile)
    assert _count(f, rd.STRAIGHT) > 200  # the straight sections
    assert _count(f, rd.LOCO) > 50  # the locomotive
    assert _count(f, rd.OBSTACLE) > 20  # the obstacle


def test_frame_follows_the_state(env):
    first = env.render()
    top, bottom = rd.GAUGE[1] + 2, rd.GAUGE[3] - 2

    def bar(f):
        return _count(f[top:bottom, rd.GAUGE[0]:rd.GAUGE[2]], rd.SPEED)

    for _ in range(100):
        *_, info = env.step(600)
    later = env.render()
    assert not np.array_equal(first, later)
    assert 0.5 < info["speed_mps"] < 2.83
    assert bar(first) == 0 and bar(later) > 100  # the gauge fills with the speed
    for _ in range(200):
        *_, info = env.step(600)
    assert info["speed_mps"] > 2.83  # over the limit: the bar turns red
    assert _count(env.render()[top:bottom, rd.GAUGE[0]:rd.GAUGE[2]], rd.OVER) > bar(later)


def test_no_obstacle_no_red(env):
    env.reset(seed=0, options={"scenario": "none"})
    assert _count(env.render(), rd.OBSTACLE) == 0


def test_render_without_mode_warns():
    e = MineLocoEnv()
    e.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert e.render() is None


def test_centreline_curves_only_on_curves():
    from minerail.config import load_config

    track = load_config("paper").track.bundle()
    s, x, y, k = rd.centreline(track)
    assert k > 1.0
    straight = s <= 50.0
    assert np.allclose(y[straight], 0.0)
    heading = np.degrees(np.arctan2(y[-1] - y[-2], x[-1] - x[-2]))
    assert heading == pytest.approx(np.degrees(50.0 / 220.48) * k, rel=0.02)
