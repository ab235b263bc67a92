"""Polach's creep-force model (Wear 258 (2005) 992-1000) as implemented in the core, against a
plain re-computation of the published formula with the library's exp and atan."""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import pytest

from minerail.physics.adhesion import creep_curve, creep_force, exp_neg, fast_atan
from minerail.physics.params import AdhesionParams, polach_coefficients

CONTACT = 1.0e6
Q = 7355.0


def polach_reference(creep: float, speed: float, load: float, adh: np.ndarray,
                     contact: float = CONTACT) -> float:
    """F/Q of Polach's model, written from the paper's equations (slip velocity w = s v)."""
    a = adh[0]
    w = abs(creep * speed)
    mu = a["mu0"] * ((1 - a["a"]) * math.exp(-a["b"] * w) + a["a"])
    e = math.pi * contact * abs(creep) / (4 * load * mu)
    ka, ks = a["ka"], a["ks"]
    f = 2 * mu / math.pi * (ka * e / (1 + (ka * e) ** 2) + math.atan(ks * e))
    return math.copysign(f, creep)


def test_published_dry_and_wet_parameter_sets_are_reproduced():
    dry = polach_coefficients(0.55)
    wet = polach_coefficients(0.30)
    fields = ["a", "b", "ka", "ks"]
    assert [dry[0][k] for k in fields] == pytest.approx([0.40, 0.60, 1.00, 0.40])
    assert [wet[0][k] for k in fields] == pytest.approx([0.40, 0.20, 0.30, 0.10])


def test_explicit_coefficients_override_the_fits():
    a = AdhesionParams(mu0=0.3, a_ratio=0.5, b_spm=1.0, k_a=0.7, k_s=0.2).bundle()
    assert list(a[0].tolist()) == pytest.approx([0.3, 0.5, 1.0, 0.7, 0.2])


@pytest.mark.parametrize("mu0", [0.05, 0.2, 0.4, 0.6])
@pytest.mark.parametrize("speed", [0.05, 1.0, 2.83, 10.0])
def test_creep_force_matches_the_published_formula(mu0, speed):
    adh = polach_coefficients(mu0)
    creep = np.concatenate([-np.geomspace(1e-6, 1.0, 60), np.geomspace(1e-6, 1.0, 60)])
    got = creep_curve(creep, speed, Q, adh, CONTACT)
    want = np.array([polach_reference(c, speed, Q, adh) for c in creep])
    assert got == pytest.approx(want, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("mu0", [0.2, 0.4])
def test_adhesion_rises_to_a_peak_then_falls(mu0):
    creep = np.geomspace(1e-5, 1.0, 500)
    f = creep_curve(creep, 2.0, Q, polach_coefficients(mu0), CONTACT)
    i = int(np.argmax(f))
    assert 0 < i < len(f) - 1, "the peak is inside the creep range"
    assert np.all(np.diff(f[: i + 1]) > 0), "rises monotonically up to the peak"
    assert np.all(np.diff(f[i:]) < 0), "falls monotonically after it"
    assert f[-1] < 0.9 * f[i]
    assert 0.3 * mu0 < f[i] < mu0  # the peak lies below mu0 (the friction falls with slip)


def test_adhesion_falls_with_slip_velocity_at_equal_creep():
    adh = polach_coefficients(0.4)
    creep = np.array([0.2, 0.5, 1.0])
    slow = creep_curve(creep, 0.5, Q, adh, CONTACT)
    fast = creep_curve(creep, 5.0, Q, adh, CONTACT)  # ten times the slip velocity
    assert np.all(fast < slow)


def test_wet_rail_is_below_dry_rail_at_every_creep():
    creep = np.geomspace(1e-5, 1.0, 200)
    for speed in (0.2, 2.0, 5.0):
        wet = creep_curve(creep, speed, Q, polach_coefficients(0.2), CONTACT)
        dry = creep_curve(creep, speed, Q, polach_coefficients(0.4), CONTACT)
        assert np.all(wet < dry)
    peaks = [creep_curve(creep, 2.0, Q, polach_coefficients(m), CONTACT).max()
             for m in (0.05, 0.1, 0.2, 0.3, 0.4, 0.6)]
    assert np.all(np.diff(peaks) > 0)


@pytest.mark.parametrize("mu0", [0.05, 0.4])
def test_slope_is_the_derivative_at_fixed_friction_and_denominator(mu0):
    adh = polach_coefficients(mu0).copy()
    adh[0]["b"] = 0.0  # freeze mu: the slope excludes the friction fall-off by definition
    for w in (1e-4, 3e-3, 0.05, 0.5):
        den = 2.0
        f, k = creep_force(w, den, Q, adh, CONTACT)
        h = 1e-6 * w
        fp, _ = creep_force(w + h, den, Q, adh, CONTACT)
        fm, _ = creep_force(w - h, den, Q, adh, CONTACT)
        num = (fp - fm) / (2 * h)
        assert k == pytest.approx(max(num, 0.0), rel=1e-5, abs=1e-6 * Q)


def test_no_force_without_load_or_slip():
    adh = polach_coefficients(0.4)
    assert creep_force(0.01, 1.0, 0.0, adh, CONTACT) == (0.0, 0.0)
    f, k = creep_force(0.0, 1.0, Q, adh, CONTACT)
    assert f == 0.0 and k > 0.0


@nb.njit(cache=False)
def _map_atan(x):
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = fast_atan(x[i])
    return out


@nb.njit(cache=False)
def _map_exp(x):
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = exp_neg(x[i])
    return out


def test_inline_atan_is_accurate_to_a_few_ulp_everywhere():
    x = np.concatenate([np.linspace(-5, 5, 100001), np.geomspace(1e-12, 1e15, 20001),
                        -np.geomspace(1e-12, 1e15, 2001), [0.0]])
    ref = np.arctan(x)
    got = _map_atan(x)
    rel = np.abs(got - ref) / np.maximum(np.abs(ref), 1e-300)
    assert rel.max() < 1e-15
    assert _map_atan(np.array([np.inf, -np.inf])).tolist() == pytest.approx(
        [math.pi / 2, -math.pi / 2])
    assert math.isnan(_map_atan(np.array([np.nan]))[0])


def test_inline_exp_is_accurate_to_a_few_ulp_on_its_range():
    x = np.concatenate([np.linspace(0, 50, 200001), np.geomspace(1e-14, 50, 20001)])
    rel = np.abs(_map_exp(x) - np.exp(-x)) / np.exp(-x)
    assert rel.max() < 1e-15
    assert _map_exp(np.array([80.0, np.inf]))[0] == pytest.approx(math.exp(-50.0))
    assert math.isnan(_map_exp(np.array([np.nan]))[0])
