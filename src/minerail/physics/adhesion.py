"""Polach's wheel/rail creep-force model (O. Polach, Wear 258 (2005) 992-1000).

F/Q = (2 mu / pi) [ kA e / (1 + (kA e)^2) + atan(kS e) ],
e   = pi G a b c11 |s| / (4 Q mu),      mu = mu0 [ (1 - A) exp(-B |w|) + A ],

with creep s and slip velocity w. ``contact_n`` is G a b c11.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba as nb
import numpy as np

# Fast-math flags of the compiled core: none. The compiled code is plain IEEE double arithmetic
# (no "afn" approximate functions, no "arcp" reciprocals, no "reassoc"/"contract" reordering or
# fusing), so that its results do not depend on which instructions LLVM picks for the host CPU:
# the same inputs give the same bits on every x86-64 CPU that runs the same libraries. Dropping
# the earlier {"nsz", "arcp", "afn"} changed no bit of any golden trace on the machine they were
# captured on and no measurable speed (benchmarks/bench_physics.py, alternating runs).
# Never "nnan"/"ninf": the core must keep producing (and detecting) NaN and inf.
FASTMATH: set[str] = set()

_TWO_OVER_PI = 2.0 / math.pi
_HALF_PI = 0.5 * math.pi
_QUARTER_PI = 0.25 * math.pi
_PI_OVER_4 = math.pi / 4.0
JIT = {"cache": True, "error_model": "numpy"}  # IEEE division: inf/nan, no Python checks

# atan(t) = t + t z g(z), z = t^2, |t| <= tan(pi/8): g is a degree-9 polynomial fitted for this
# project (Chebyshev interpolation of (atan(sqrt z)/sqrt z - 1)/z on [0, tan(pi/8)^2] in
# 60-digit arithmetic, rounded to double); relative error of atan <= 3e-16 (tested).
_ATAN_G = (
    -0.3333333333333325,
    0.19999999999898407,
    -0.1428571426609662,
    0.11111109636534361,
    -0.09090852557176049,
    0.0769105515839315,
    -0.06649613695291669,
    0.05736332165907643,
    -0.04483334622272886,
    0.02275052699336167,
)
_TAN_PI_8 = 0.41421356237309503
_TAN_3PI_8 = 2.414213562373095

# exp(-x) = exp(-k/16) exp(-r), k = floor(16 x), r in [0, 1/16): a table and a degree-8 Taylor
# polynomial (truncation error < 5e-17). x is capped at 50, so mu never reaches 0 when A = 0.
_EXP_STEPS = 16
_EXP_CAP = 50.0
_EXP_TABLE = np.exp(-np.arange(int(_EXP_CAP * _EXP_STEPS) + 1) / _EXP_STEPS)


@nb.njit(fastmath=FASTMATH, inline="always", **JIT)
def fast_atan(x):
    """atan(x) to a few ulp without a library call (NaN in, NaN out): the reductions
    atan(x) = pi/4 + atan((x-1)/(x+1)) and pi/2 - atan(1/x) onto |t| <= tan(pi/8), then
    a polynomial evaluated by Estrin's scheme (short dependency chains)."""
    ax = abs(x)
    if ax <= _TAN_PI_8:
        t = ax
        off = 0.0
    elif ax <= _TAN_3PI_8:
        t = (ax - 1.0) / (ax + 1.0)
        off = _QUARTER_PI
    else:
        t = -1.0 / ax
        off = _HALF_PI
    z = t * t
    z2 = z * z
    z4 = z2 * z2
    g = ((_ATAN_G[0] + _ATAN_G[1] * z) + (_ATAN_G[2] + _ATAN_G[3] * z) * z2) \
        + ((_ATAN_G[4] + _ATAN_G[5] * z) + (_ATAN_G[6] + _ATAN_G[7] * z) * z2) * z4 \
        + (_ATAN_G[8] + _ATAN_G[9] * z) * (z4 * z4)
    a = off + (t + t * z * g)
    return -a if x < 0.0 else a


@nb.njit(fastmath=FASTMATH, inline="always", **JIT)
def _exp_taylor(r):
    """exp(-r) for 0 <= r < 1/16: Taylor polynomial of degree 8 by Estrin's scheme."""
    r2 = r * r
    r4 = r2 * r2
    return ((1.0 - r) + (0.5 - r * (1.0 / 6.0)) * r2) \
        + ((1.0 / 24.0 - r * (1.0 / 120.0)) + (1.0 / 720.0 - r * (1.0 / 5040.0)) * r2) * r4 \
        + (1.0 / 40320.0) * (r4 * r4)


@nb.njit(fastmath=FASTMATH, inline="always", **JIT)
def exp_neg(x):
    """exp(-x) for 0 <= x <= 50 without a library call; exp(-50) beyond, NaN stays NaN.
    Small x (an adhering wheel) skips the table, which shortens the dependency chain."""
    if x < 1.0 / _EXP_STEPS:
        return _exp_taylor(x)
    xc = _EXP_CAP if x > _EXP_CAP else x
    k = int(xc * _EXP_STEPS) if xc > 0.0 else 0
    return _EXP_TABLE[k] * _exp_taylor(xc - k * (1.0 / _EXP_STEPS))


# Polach's coefficients of one adhesion record unpacked for :func:`polach`: values, not an
# array, so that after inlining they live in registers (the batched kernel fills them from its
# lanes, :mod:`minerail.physics.dynamics`).
Coefficients = namedtuple("Coefficients", (
    "mu_inf",  # A mu0: the friction coefficient at infinite slip velocity
    "mu_fall",  # (1 - A) mu0: the part of mu0 that falls off with the slip velocity
    "b_fall",  # B, s/m: the rate of that fall-off
    "ka",  # kA: Polach's reduction factor in the adhesion area
    "ks",  # kS: Polach's reduction factor in the slip area
))


@nb.njit(fastmath=FASTMATH, inline="always", **JIT)
def coefficients(a):
    """:data:`Coefficients` of the adhesion record ``a`` (a row of the adhesion bundle)."""
    mu_inf = a.mu0 * a.a
    return Coefficients(mu_inf, a.mu0 - mu_inf, a.b, a.ka, a.ks)


@nb.njit(fastmath=FASTMATH, inline="always", **JIT)
def polach(slip_mps, denom_mps, load_n, c, c_eps):
    """(creep force, slope dF/dw, de/dw) with the coefficients ``c`` unpacked
    (:data:`Coefficients`: ``mu_inf = A mu0``, ``mu_fall = (1 - A) mu0``, ``b_fall = B``, kA,
    kS) and ``c_eps = pi G a b c11 / 4``. The last value, the rate of Polach's gradient ``e``
    with the slip velocity, tells the integrator how far along the curve a slip change goes."""
    mu_inf, mu_fall, b_fall, ka, ks = c.mu_inf, c.mu_fall, c.b_fall, c.ka, c.ks
    if load_n <= 0.0:
        return 0.0, 0.0, 0.0
    # Two divisions: 1/(Q mu d) gives e and the slope's scale, 1/((1+x^2)(1+y^2)) both
    # reciprocals of the Polach terms; the product cannot overflow (e < 1e32 for any valid
    # parameters, since |w| <= 2 d and mu >= mu0 exp(-50)).
    aw = abs(slip_mps)
    c_aw = c_eps * aw
    qd = load_n * denom_mps
    mu = mu_fall * exp_neg(b_fall * aw) + mu_inf
    inv_qmud = 1.0 / (mu * qd)
    e = c_aw * inv_qmud
    qmu = load_n * mu
    ka_e = ka * e
    ks_e = ks * e
    da = 1.0 + ka_e * ka_e
    ds = 1.0 + ks_e * ks_e
    rr = 1.0 / (da * ds)
    inv = ds * rr
    f = _TWO_OVER_PI * qmu * (ka_e * inv + fast_atan(ks_e))
    # dF/dw = (2 Q mu / pi) dPolach/de * de/dw with de/dw = c_eps / (Q mu d)
    slope = (_TWO_OVER_PI * c_eps) * (qmu * inv_qmud) * (ka * (1.0 - ka_e * ka_e) * inv * inv
                                                         + ks * da * rr)
    if slope < 0.0:
        slope = 0.0
    if slip_mps < 0.0:
        f = -f
    return f, slope, c_eps * inv_qmud


@nb.njit(fastmath=FASTMATH, **JIT)
def creep_force(slip_mps, denom_mps, load_n, adh, contact_n):
    """Creep force (N, signed like the slip) and its slope dF/dw (N s/m, >= 0) at fixed
    denominator. The slope excludes the friction fall-off with slip velocity, which is
    slow compared with the contact stiffness and is integrated explicitly. ``adh`` is the
    adhesion bundle (:func:`minerail.physics.params.polach_coefficients`)."""
    f, slope, _ = polach(slip_mps, denom_mps, load_n, coefficients(adh[0]),
                         _PI_OVER_4 * contact_n)
    return f, slope


@nb.njit(**JIT)
def creep_curve(creep, speed_mps, load_n, adh, contact_n):
    """Adhesion coefficient F/Q at each creep for a wheel over rail at ``speed_mps``.

    For plots and tests: creep s relative to the vehicle speed, slip velocity w = s * speed."""
    out = np.empty(creep.shape[0])
    for i in range(creep.shape[0]):
        f, _ = creep_force(creep[i] * speed_mps, abs(speed_mps), load_n, adh, contact_n)
        out[i] = f / load_n
    return out


_GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)
_W_MIN = 1e-6  # smallest slip velocity searched, m/s
_W_MAX = 10.0  # largest traction slip velocity searched, m/s


# --- the peak of the creep curve ---------------------------------------------------------------
@nb.njit(cache=True, inline="always")
def _creep_at(log_w, v, load, adh, contact, veps, braking):
    """|creep force| at slip velocity exp(log_w): forward spin (traction) or slide (braking)."""
    w = math.exp(log_w)
    if braking:
        f, _ = creep_force(-w, max(v, abs(v - w), veps), load, adh, contact)
        return -f
    f, _ = creep_force(w, max(v, v + w, veps), load, adh, contact)
    return f


@nb.njit(cache=True)
def peak_creep(speed_mps, load_n, adh, contact_n, veps_mps, braking):
    """(largest creep force in N >= 0, slip velocity magnitude in m/s where it occurs) of one
    wheelset at body speed ``speed_mps`` under normal load ``load_n``: forward (traction) or
    backward (``braking``), with the creep denominator max(|v|, |omega r|, v_eps) of the
    physics core. A braked wheel can slide down to locking (slip velocity -v) but not
    reverse. Slip velocities below the peak's are the stable side of the creep curve."""
    v = abs(speed_mps)
    if load_n <= 0.0:
        return 0.0, 0.0
    lo = math.log(_W_MIN)
    hi = math.log(_W_MAX)
    if braking:
        if v <= _W_MIN:
            return 0.0, 0.0
        hi = math.log(v)
    n = 48
    best = -1.0
    ibest = 0
    step = (hi - lo) / (n - 1)
    for i in range(n):
        f = _creep_at(lo + i * step, v, load_n, adh, contact_n, veps_mps, braking)
        if f > best:
            best = f
            ibest = i
    a = lo + max(ibest - 1, 0) * step
    b = lo + min(ibest + 1, n - 1) * step
    # golden-section refinement of the bracket around the best sample (the curve is unimodal
    # in log slip velocity: it rises through the adhesion area and falls as mu(w) decays)
    c = b - _GOLDEN * (b - a)
    d = a + _GOLDEN * (b - a)
    fc = _creep_at(c, v, load_n, adh, contact_n, veps_mps, braking)
    fd = _creep_at(d, v, load_n, adh, contact_n, veps_mps, braking)
    for _ in range(40):
        if fc > fd:
            b = d
            d = c
            fd = fc
            c = b - _GOLDEN * (b - a)
            fc = _creep_at(c, v, load_n, adh, contact_n, veps_mps, braking)
        else:
            a = c
            c = d
            fc = fd
            d = a + _GOLDEN * (b - a)
            fd = _creep_at(d, v, load_n, adh, contact_n, veps_mps, braking)
    w_best = lo + ibest * step
    if fc > best:
        best = fc
        w_best = c
    if fd > best:
        best = fd
        w_best = d
    return best, math.exp(w_best)


@nb.njit(cache=True)
def peak_creep_force(speed_mps, load_n, adh, contact_n, veps_mps, braking):
    """The largest creep force (N, >= 0) of one wheelset; see :func:`peak_creep`."""
    f, _ = peak_creep(speed_mps, load_n, adh, contact_n, veps_mps, braking)
    return f
