"""The Python stepper: one control step of the compiled core per call, and open-loop runs.

>>> from minerail.config import load_config
>>> loco = Locomotive.from_config(load_config("straight"))
>>> s = loco.reset(speed_mps=0.0)
>>> for _ in range(100):
...     s = loco.step(torque_nm=100.0)
>>> round(s.time_s, 2)
1.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numba as nb
import numpy as np

from minerail.errors import ConfigError
from minerail.physics import dynamics as dyn
from minerail.physics.adhesion import JIT
from minerail.physics.params import (
    AdhesionParams,
    ConsistParams,
    IntegratorParams,
    VehicleParams,
    polach_coefficients,
)
from minerail.physics.setup import PhysicsSetup
from minerail.physics.track import Track

# --- summary of an open-loop run (filled by the compiled driver) ---------------------------
SUMMARY_FIELDS = (
    "max_speed_mps",
    "min_speed_mps",
    "stop_time_s",  # first standstill after moving (substep resolution), nan if none
    "stop_position_m",
    "limit_time_s",  # first time the speed reached the section's limit, nan if never
    "limit_position_m",
    "spin",  # 1 if any axle spun at any time
    "slide",
    "reversed",  # 1 if the direction of travel changed (both signs beyond the stop speed)
    "peak_abs_creep",  # largest |creep| of an axle at the samples, while it moves > spin_slip
    "steps",  # control steps completed
    "ok",  # 0 if the state became non-finite
    "min_speed_after_stop_mps",  # slowest (most negative) speed after the first stop, nan if none
    "max_wheel_speed_mps",  # largest |omega r| of an axle at the samples
    "wheel_overspeed_s",  # time (control steps) with a wheel above twice the rolling speed
)
(
    U_VMAX,
    U_VMIN,
    U_STOP_T,
    U_STOP_X,
    U_LIMIT_T,
    U_LIMIT_X,
    U_SPIN,
    U_SLIDE,
    U_REVERSED,
    U_PEAK_CREEP,
    U_STEPS,
    U_OK,
    U_VMIN_AFTER_STOP,
    U_MAX_WHEEL,
    U_OVERSPEED,
) = range(len(SUMMARY_FIELDS))
N_SUMMARY = len(SUMMARY_FIELDS)

OPEN_LOOP_DTYPE = np.dtype([
    ("n_sub", np.int64),  # physics substeps per control step
    ("dt", np.float64),  # the substep, s
    ("hold", np.bool_),  # the driving torque follows hold_torque
    ("every", np.int64),  # record the state after every ``every``-th control step (>= 1)
], align=True)
"""The settings of an :func:`open_loop` run, one record (a 0-d array)."""


@nb.njit(**JIT)
def hold_torque(torque_nm, speed_mps, limit_mps):
    """The speed hold of the paper's torque study: a driving torque is cut at the section's
    limit and re-applied below it; a braking (negative) torque is cut once the vehicle stands
    or moves backwards and re-applied if it moves forward again. The hold keeps 0 <= v <= limit
    as far as the torque can; it never drives the vehicle backwards on its own."""
    if torque_nm > 0.0 and speed_mps >= limit_mps:
        return 0.0
    if torque_nm < 0.0 and speed_mps <= 0.0:
        return 0.0
    return torque_nm


@nb.njit(**JIT)
def _refine(prev, state, p, adh, track, settings, what, level):
    """Replay the control step from ``prev`` to ``state`` substep by substep at the motor torque
    and brake it applied (``state``'s) and return (time, position) of the first substep at
    which |v| <= level (``what`` = 0) or v >= level (``what`` = 1); ``settings`` is
    :func:`open_loop`'s."""
    run = settings[()]
    n_sub, dt = run.n_sub, run.dt
    motor_nm, brake_nm = state[dyn.S_MOTOR_TORQUE], state[dyn.S_BRAKE_APPLIED]
    tmp = prev.copy()
    for _ in range(n_sub):
        dyn.substep(tmp, p, adh, track, motor_nm, brake_nm, dt)
        v = tmp[dyn.S_V]
        if (what == 0 and abs(v) <= level) or (what == 1 and v >= level):
            return tmp[dyn.S_T], tmp[dyn.S_X]
    return tmp[dyn.S_T], tmp[dyn.S_X]


@nb.njit(**JIT)
def open_loop(state, p, adh, track, commands, settings, out, summary):
    """Run ``len(torque)`` control steps with ``commands`` = (``torque``, ``brake``), the
    commands ``torque[k]``, ``brake[k]`` of step ``k``, from the state ``state`` of the vehicle,
    adhesion and track bundles; ``settings`` is a 0-d array of :data:`OPEN_LOOP_DTYPE`
    (``n_sub`` substeps of ``dt`` per control step; with ``hold`` the driving torque follows
    :func:`hold_torque`). The state is recorded into ``out`` at the start and after every
    ``every``-th step (and after the last); ``summary`` gets the ``SUMMARY_FIELDS`` over all
    steps. Stops early if the state becomes non-finite. Returns the number of rows written."""
    torque, brake = commands
    run = settings[()]
    n_sub, dt, hold, every = run.n_sub, run.dt, run.hold, run.every
    n = torque.shape[0]
    eps = p[0].stop_speed
    v = state[dyn.S_V]
    summary[:] = 0.0
    summary[U_VMAX] = v
    summary[U_VMIN] = v
    summary[U_STOP_T] = math.nan
    summary[U_STOP_X] = math.nan
    summary[U_LIMIT_T] = math.nan
    summary[U_LIMIT_X] = math.nan
    summary[U_VMIN_AFTER_STOP] = math.nan
    summary[U_OK] = 1.0
    direction = 0.0 if abs(v) <= eps else math.copysign(1.0, v)
    moved = direction != 0.0
    prev = state.copy()
    out[0] = state
    rows = 1
    for k in range(n):
        prev[:] = state
        sec = dyn.section_index(track, state[dyn.S_X], int(state[dyn.S_SEC]))
        limit = track[sec].limit
        tq = torque[k]
        if hold:
            tq = hold_torque(tq, state[dyn.S_V], limit)
        ok = dyn.advance(state, p, adh, track, tq, brake[k], n_sub, dt)
        v = state[dyn.S_V]
        if not ok:
            summary[U_OK] = 0.0
            out[rows] = state
            rows += 1
            summary[U_STEPS] = k + 1
            return rows
        summary[U_VMAX] = max(summary[U_VMAX], v)
        summary[U_VMIN] = min(summary[U_VMIN], v)
        if state[dyn.S_SPIN] > 0.0:
            summary[U_SPIN] = 1.0
        if state[dyn.S_SLIDE] > 0.0:
            summary[U_SLIDE] = 1.0
        # creep is a ratio to max(|v|, |omega r|): at standstill it means nothing, so the
        # peak counts axles moving faster than the spin threshold's slip velocity only
        for i, om in ((dyn.S_CREEP1, state[dyn.S_W1]), (dyn.S_CREEP2, state[dyn.S_W2])):
            if max(abs(v), abs(om * p[0].radius)) > p[0].spin_vel:
                summary[U_PEAK_CREEP] = max(summary[U_PEAK_CREEP], abs(state[i]))
        # a wheel turning faster than twice its rolling speed (and by more than the spin
        # threshold's slip velocity, which is what "faster" means at a standstill)
        wheel = max(abs(state[dyn.S_W1]), abs(state[dyn.S_W2])) * p[0].radius
        summary[U_MAX_WHEEL] = max(summary[U_MAX_WHEEL], wheel)
        if wheel > 2.0 * abs(v) + p[0].spin_vel:
            summary[U_OVERSPEED] += n_sub * dt
        # a stop: the speed falls to the stop speed, or passes through zero within the step
        # (the core stops the body at zero there, so the replay finds the standstill)
        passed = direction != 0.0 and v * direction < 0.0
        if moved and math.isnan(summary[U_STOP_T]) and (abs(v) <= eps or passed):
            summary[U_STOP_T], summary[U_STOP_X] = _refine(prev, state, p, adh, track, settings,
                                                           0, eps)
        if abs(v) > eps:
            d = math.copysign(1.0, v)
            if direction != 0.0 and d != direction:
                summary[U_REVERSED] = 1.0
            direction = d
            moved = True
        if not math.isnan(summary[U_STOP_T]):
            if math.isnan(summary[U_VMIN_AFTER_STOP]) or v < summary[U_VMIN_AFTER_STOP]:
                summary[U_VMIN_AFTER_STOP] = v
        if math.isnan(summary[U_LIMIT_T]) and v >= limit:
            summary[U_LIMIT_T], summary[U_LIMIT_X] = _refine(prev, state, p, adh, track,
                                                             settings, 1, limit)
        if (k + 1) % every == 0 or k == n - 1:
            out[rows] = state
            rows += 1
    summary[U_STEPS] = n
    return rows


# Commands beyond this are not a torque any motor of this size could be asked for (1000 times
# the CTY1.5/6's 450 N m): refused as input errors rather than clipped.
ABSURD_COMMAND_NM = 1.0e6


# Reset states beyond these are not a state of this vehicle on a mine track: refused (the
# speed bound is the range of mdp.initial_speed_mps, seven times the CTY1.5/6's top speed).
MAX_START_SPEED_MPS = 20.0
MAX_START_POSITION_M = 1.0e6


def check_command(name: str, value, brake: bool = False) -> float:
    """``value`` as a float if it is a number (not text) and a finite command within
    +-ABSURD_COMMAND_NM (a brake command: within [0, ABSURD_COMMAND_NM]), else a ValueError
    (:class:`ConfigError`) naming the argument."""
    if isinstance(value, str | bytes) or not isinstance(value, int | float | np.number):
        if not (isinstance(value, np.ndarray) and value.ndim == 0
                and value.dtype.kind in "biuf"):
            raise ConfigError(f"{name} = {value!r} must be a number")
    x = float(value)
    if not math.isfinite(x) or abs(x) > ABSURD_COMMAND_NM:
        raise ConfigError(f"{name} = {value!r} must be a finite number within "
                          f"+-{ABSURD_COMMAND_NM:g} N m")
    if brake and x < 0.0:
        raise ConfigError(f"{name} = {value!r} must be >= 0 (a brake command, N m)")
    return x


def check_commands(name: str, values: np.ndarray, brake: bool = False) -> None:
    """:func:`check_command` on every entry of an array (the first bad one is named)."""
    bad = ~np.isfinite(values) | (np.abs(values) > ABSURD_COMMAND_NM)
    if bad.any():
        k = int(np.argmax(bad))
        raise ConfigError(f"{name}[{k}] = {float(values[k])!r} must be a finite number within "
                          f"+-{ABSURD_COMMAND_NM:g} N m")
    if brake and (values < 0.0).any():
        k = int(np.argmax(values < 0.0))
        raise ConfigError(f"{name}[{k}] = {float(values[k])!r} must be >= 0 (a brake command, "
                          "N m)")


def command_array(name: str, values, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``values`` as a float64 array of numbers (text refused), broadcast to ``shape`` if
    given, else 1-D; one ConfigError naming the argument."""
    raw = np.asarray(values)
    if raw.dtype.kind not in "biuf":
        raise ConfigError(f"{name} must hold numbers (N m), not {raw.dtype}.")
    arr = raw.astype(np.float64)
    if shape is None:
        if arr.ndim != 1:
            raise ConfigError(f"{name} must be a 1-D sequence, one value per control step.")
        return np.ascontiguousarray(arr)
    try:
        return np.broadcast_to(arr, shape).copy()
    except ValueError:
        raise ConfigError(f"{name} has shape {arr.shape}; give one value or one per control "
                          f"step ({shape[0]}).") from None


def trace_rows(n_steps: int, every: int) -> int:
    """Rows :func:`open_loop` writes for ``n_steps`` steps recorded every ``every`` steps."""
    return 1 + n_steps // every + (1 if n_steps % every else 0)


class LocoState:
    """A read-only snapshot of the state vector with named fields (see ``STATE_FIELDS``)."""

    __slots__ = ("_s",)

    def __init__(self, s: np.ndarray):
        self._s = s

    def __getattr__(self, name: str) -> float:
        try:
            return float(self._s[_FIELD_INDEX[name]])
        except KeyError:
            raise AttributeError(name) from None

    @property
    def spin(self) -> bool:
        return bool(self._s[dyn.S_SPIN])

    @property
    def slide(self) -> bool:
        return bool(self._s[dyn.S_SLIDE])

    @property
    def section(self) -> int:
        return int(self._s[dyn.S_SEC])

    @property
    def array(self) -> np.ndarray:
        return self._s

    def as_dict(self) -> dict[str, float]:
        d = {k: float(self._s[i]) for i, k in enumerate(dyn.STATE_FIELDS)}
        d["spin"] = self.spin
        d["slide"] = self.slide
        d["section"] = self.section
        return d

    def __repr__(self) -> str:
        return (f"LocoState(t={self.time_s:.3f} s, x={self.position_m:.3f} m, "
                f"v={self.speed_mps:.4f} m/s)")


_FIELD_INDEX = {k: i for i, k in enumerate(dyn.STATE_FIELDS)}


@dataclass
class Locomotive:
    """The locomotive on a track, advanced by the compiled core one control step at a time."""

    vehicle: VehicleParams
    track: Track
    mu0: float = 0.4
    integrator: IntegratorParams = IntegratorParams()
    adhesion: AdhesionParams | None = None
    consist: ConsistParams | None = None

    def __post_init__(self) -> None:
        self.p = self.vehicle.bundle(self.consist)
        self.track_array = self.track.bundle()
        self.n_sub = self.integrator.substeps
        self.dt = self.integrator.dt_physics_s
        self.set_mu0(self.mu0)
        self.state = dyn.new_state()
        self.reset()

    @classmethod
    def from_config(cls, cfg: PhysicsSetup, mu0: float | None = None) -> Locomotive:
        return cls(vehicle=cfg.vehicle, track=cfg.track,
                   mu0=cfg.adhesion.mu0 if mu0 is None else mu0,
                   integrator=cfg.integrator, adhesion=cfg.adhesion,
                   consist=getattr(cfg, "consist", None))

    def set_mu0(self, mu0: float) -> None:
        from minerail.records import check_value

        meta = {f.name: f for f in fields(AdhesionParams)}["mu0"].metadata
        self.mu0 = check_value("mu0", mu0, meta, float)
        if self.adhesion is not None:
            self.adh = self.adhesion.bundle(self.mu0)
        else:
            self.adh = polach_coefficients(self.mu0)

    def reset(self, position_m: float = 0.0, speed_mps: float = 0.0,
              reverser: int | None = None) -> LocoState:
        """Place the vehicle rolling without slip; the reverser points along ``speed_mps``
        unless given (+1 forward, -1 reverse)."""
        for name, value, hi in (("position_m", position_m, MAX_START_POSITION_M),
                                ("speed_mps", speed_mps, MAX_START_SPEED_MPS)):
            try:
                x = check_command(name, value)
            except ConfigError:
                x = math.inf
            if not abs(x) <= hi:
                raise ConfigError(f"reset {name} = {value!r} is out of range; allowed a "
                                  f"finite number within +-{hi:g}.")
        if reverser is not None and reverser not in (1, -1):
            raise ConfigError(f"reverser = {reverser!r} is not allowed; choose 1 or -1.")
        dyn.init_state(self.state, float(position_m), float(speed_mps),
                       self.vehicle.wheel_radius_m, self.track_array)
        if reverser is not None:
            self.state[dyn.S_REVERSER] = float(reverser)
        return LocoState(self.state.copy())

    def set_reverser(self, direction: int) -> bool:
        """Request the reverser (+1 forward, -1 reverse); accepted only at standstill. Returns
        whether it now points that way."""
        if direction not in (1, -1):
            raise ValueError(f"direction = {direction!r} must be 1 (forward) or -1 (reverse)")
        return bool(dyn.set_reverser(self.state, self.p, float(direction)))

    def step(self, torque_nm: float, brake_nm: float = 0.0) -> LocoState:
        """Apply ``torque_nm`` per axle (and a hydraulic brake command) for one control step.
        The realistic vehicle passes them through its envelope (:mod:`minerail.physics.envelope`);
        a non-finite or absurd command (beyond +-ABSURD_COMMAND_NM) is refused."""
        dyn.advance(self.state, self.p, self.adh, self.track_array,
                    check_command("torque_nm", torque_nm),
                    check_command("brake_nm", brake_nm, brake=True),
                    self.n_sub, self.dt)
        return LocoState(self.state.copy())

    def run(self, torque_nm, brake_nm=0.0, speed_hold: bool = False, every: int = 1
            ) -> tuple[np.ndarray, dict[str, float]]:
        """Open-loop run from the current state: one control step per entry of ``torque_nm``
        (an array; ``brake_nm`` a scalar or an array of the same length), optionally under the
        speed hold (:func:`hold_torque`). Returns the recorded states (rows of ``STATE_FIELDS``,
        the first the initial state, then every ``every``-th step and the last) and the summary
        (``SUMMARY_FIELDS``; times and positions are nan where the event did not happen)."""
        torque = command_array("torque_nm", torque_nm)
        brake = command_array("brake_nm", brake_nm, torque.shape)
        check_commands("torque_nm", torque)
        check_commands("brake_nm", brake, brake=True)
        if every < 1:
            raise ConfigError(f"every = {every} must be >= 1.")
        out = np.empty((trace_rows(torque.shape[0], every), dyn.N_STATE))
        summary = np.zeros(N_SUMMARY)
        settings = np.zeros((), OPEN_LOOP_DTYPE)
        settings["n_sub"], settings["dt"] = self.n_sub, self.dt
        settings["hold"], settings["every"] = bool(speed_hold), int(every)
        rows = open_loop(self.state, self.p, self.adh, self.track_array, (torque, brake),
                         settings, out, summary)
        result = {k: float(summary[i]) for i, k in enumerate(SUMMARY_FIELDS)}
        return out[:rows], result

    @property
    def mass_kg(self) -> float:
        """The mass the body equation accelerates: the locomotive and its cars."""
        return float(self.p[0]["mass"])

    @property
    def ok(self) -> bool:
        return bool(np.isfinite(self.state).all())

    @property
    def control_dt_s(self) -> float:
        return self.n_sub * self.dt
