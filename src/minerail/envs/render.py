"""A schematic frame of the environment, drawn with PIL (``render_mode="rgb_array"``).

Three panels: a plan view of the track (straight sections grey, curves orange; curvature is
exaggerated so that a 220 m radius shows), with the locomotive, the obstacle and the
destination; the speed profile so far against the speed limits along the route; and a gauge of
the speed against the current limit with the step's numbers. The static parts are drawn once.

A frame is 720 x 400 RGB, 864,000 bytes, and the env steps at 100 Hz, so a recorder that keeps
every frame (Gymnasium's ``RecordVideo`` holds a whole episode's frames until it writes the
video) holds 864 MB per 1,000 steps. ``render_every=k`` (an env argument) draws a new frame
every k control steps and at the episode's end, and hands out the frame drawn last in between:
the same array, so such a recorder holds one copy per k steps (k = 10: 86 MB per 1,000 steps)
while the video keeps its true length (``render_fps`` stays the control rate).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from minerail.config import Config
from minerail.errors import ConfigError
from minerail.scenarios.obstacles import KIND_LEADING, O_ACTIVE, O_KIND, O_POS

if TYPE_CHECKING:
    import numpy.typing as npt
    import PIL.Image
    import PIL.ImageDraw
    import PIL.ImageFont

    from minerail.physics.stepper import Locomotive

    class SimView(Protocol):
        """What a frame reads of a simulation: a live ``TaskSim``, or a recorded episode's row
        (:mod:`minerail.analysis.animation`)."""

        @property
        def loco(self) -> Locomotive: ...
        @property
        def obs(self) -> np.ndarray: ...
        @property
        def time_s(self) -> float: ...
        @property
        def position_m(self) -> float: ...
        @property
        def speed_mps(self) -> float: ...
        @property
        def mu0(self) -> float: ...
        @property
        def scenario_kind(self) -> str: ...

WIDTH, HEIGHT = 720, 400
PLAN = (0, 0, WIDTH, 190)  # plan view box: left, top, right, bottom
PROFILE = (60, 205, WIDTH - 24, 320)  # speed profile axes
GAUGE = (60, 350, WIDTH - 24, 366)  # speed gauge bar

BG = (250, 250, 246)
STRAIGHT = (120, 120, 120)
CURVE = (230, 140, 30)
LOCO = (30, 80, 200)
OBSTACLE = (210, 30, 30)
LIMIT = (40, 40, 40)
SPEED = (30, 80, 200)
TEXT = (20, 20, 20)
OVER = (210, 30, 30)

MIN_SHOWN_TURN_RAD = math.radians(35.0)  # each curve bends at least this much on screen
MAX_SHOWN_TURN_RAD = math.radians(160.0)  # ... unless the whole route would turn more


def _font(size: int) -> PIL.ImageFont.FreeTypeFont | PIL.ImageFont.ImageFont:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType sizes
        return ImageFont.load_default()


def centreline(track: np.ndarray, n_per_m: float = 2.0) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray, float]:
    """(s, x, y) points of the plan view and the curvature exaggeration used."""
    turns = [(r["end"] - r["start"]) / r["radius"] for r in track if r["radius"] > 0.0]
    k = 1.0
    if turns:
        k = max(1.0, MIN_SHOWN_TURN_RAD / min(turns))
        k = min(k, max(1.0, MAX_SHOWN_TURN_RAD / sum(turns)))
    length = track[-1]["end"]
    bounds = np.unique(np.concatenate([track["start"], track["end"]]))
    s = np.union1d(np.linspace(0.0, length, max(2, int(length * n_per_m) + 1)), bounds)
    heading = np.zeros_like(s)  # exact: each curve turns by k / R per metre inside it
    for r in track:
        if r["radius"] > 0.0:
            heading += k / r["radius"] * np.clip(s - r["start"], 0.0, r["end"] - r["start"])
    mid = 0.5 * (heading[1:] + heading[:-1])
    ds = np.diff(s)
    x = np.concatenate([[0.0], np.cumsum(np.cos(mid) * ds)])
    y = np.concatenate([[0.0], np.cumsum(np.sin(mid) * ds)])
    return s, x, y, k


def check_render_every(value: Any) -> int:
    """``render_every``: a whole number of control steps >= 1 (1: a new frame every step)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ConfigError(f"render_every = {value!r} must be a whole number of control steps "
                          ">= 1 (1: a new frame every step; 10: every 0.1 s at 100 Hz).")
    return int(value)


class Renderer:
    """Draws frames for one config; keep one per environment. ``every``: a new frame every
    that many control steps (:meth:`frame_every`)."""

    def __init__(self, cfg: Config, every: int = 1):
        self.every = check_render_every(every)
        # (trace, step, frame)
        self._last: tuple[list[tuple[float, float]], int, npt.NDArray[np.uint8]] | None = None
        self.track = cfg.track.bundle()
        self.length = float(self.track[-1]["end"])
        self.dest = cfg.mdp.destination(cfg.track)
        self.vmax = max(float(self.track["limit"].max()) * 1.4, 0.5)
        self.font = _font(12)
        self.small = _font(10)
        s, x, y, self.k = centreline(self.track)
        # fit the plan into its box, same scale on both axes, y up
        left, top, right, bottom = PLAN
        pad = 30
        span_x = max(x.max() - x.min(), 1e-9)
        span_y = max(y.max() - y.min(), 1e-9)
        scale = min((right - left - 2 * pad) / span_x, (bottom - top - 2 * pad) / span_y)
        cx = left + (right - left) / 2 - scale * (x.min() + x.max()) / 2
        cy = top + (bottom - top) / 2 + scale * (y.min() + y.max()) / 2
        self.s = s
        self.px = cx + scale * x
        self.py = cy - scale * y
        self.background = self._background()

    # --- geometry helpers -----------------------------------------------------------------
    def plan_point(self, pos: float) -> tuple[float, float, float]:
        """Pixel position and heading (radians, screen) on the plan at route position pos."""
        p = min(max(pos, 0.0), self.length)
        i = min(int(np.searchsorted(self.s, p)), len(self.s) - 1)
        j = max(i - 1, 0)
        i = max(i, 1)
        ang = math.atan2(self.py[i] - self.py[j], self.px[i] - self.px[j])
        return float(np.interp(p, self.s, self.px)), float(np.interp(p, self.s, self.py)), ang

    def _px(self, pos: float) -> float:
        left, _, right, _ = PROFILE
        return left + (right - left) * pos / self.length

    def _py(self, v: float) -> float:
        _, top, _, bottom = PROFILE
        v = min(max(v, -0.1 * self.vmax), self.vmax)
        return bottom - (bottom - top) * v / self.vmax

    def _background(self) -> PIL.Image.Image:
        from PIL import Image, ImageDraw

        img = Image.new("RGB", (WIDTH, HEIGHT), BG)
        d = ImageDraw.Draw(img)
        tr = self.track
        # plan view: sections
        for r in tr:
            m = (self.s >= r["start"]) & (self.s <= r["end"])
            pts = list(zip(self.px[m].tolist(), self.py[m].tolist(), strict=True))
            if len(pts) >= 2:
                d.line(pts, fill=CURVE if r["radius"] > 0 else STRAIGHT, width=6, joint="curve")
            mx, my, _ = self.plan_point(0.5 * (r["start"] + r["end"]))
            label = (f"R {r['radius']:.0f} m, " if r["radius"] > 0 else "") + \
                f"{r['limit']:.2f} m/s"
            d.text((mx, my + 10), label, fill=TEXT, font=self.small, anchor="mt")
        for pos, name in ((0.0, "start"), (self.dest, "destination")):
            x, y, _ = self.plan_point(pos)
            d.line([(x, y - 14), (x, y + 4)], fill=TEXT, width=2)
            d.text((x, y - 16), name, fill=TEXT, font=self.small, anchor="mb")
        if self.k > 1.0:
            d.text((6, PLAN[3] - 14), f"curvature drawn x{self.k:.0f}", fill=STRAIGHT,
                   font=self.small)
        # speed profile axes and the limit
        left, top, right, bottom = PROFILE
        d.rectangle([left, top, right, bottom], outline=STRAIGHT)
        for r in tr:
            x0, x1, yl = self._px(r["start"]), self._px(r["end"]), self._py(r["limit"])
            d.line([(x0, yl), (x1, yl)], fill=LIMIT, width=2)
            if r["radius"] > 0:
                d.rectangle([x0, bottom - 4, x1, bottom], fill=CURVE)
        for i in range(len(tr) - 1):
            x = self._px(tr[i]["end"])
            d.line([(x, self._py(tr[i]["limit"])), (x, self._py(tr[i + 1]["limit"]))],
                   fill=LIMIT, width=2)
        for v in np.arange(0.0, self.vmax + 1e-9, 1.0):
            d.text((left - 4, self._py(v)), f"{v:.0f}", fill=TEXT, font=self.small, anchor="rm")
        d.text((left - 40, top - 12), "speed m/s", fill=TEXT, font=self.small)
        for p in np.linspace(0.0, self.length, 7):
            d.text((self._px(p), bottom + 3), f"{p:.0f}", fill=TEXT, font=self.small,
                   anchor="mt")
        d.text((left - 10, bottom + 3), "x m", fill=TEXT, font=self.small, anchor="rt")
        return img

    # --- one frame --------------------------------------------------------------------------
    def frame_every(self, sim: SimView, trace: list[tuple[float, float]], state_name: str,
                    end_name: str, torque_nm: float) -> npt.NDArray[np.uint8]:
        """The frame of the step ``trace`` ends at (the episode's trace: one point at reset and
        one per step): drawn anew at steps 0, k, 2k, ... (k = ``every``), at the episode's end
        and in a new episode; else the frame drawn last, the same array (do not draw on it in
        place; copy it first)."""
        step = len(trace) - 1
        last = self._last
        if last is None or last[0] is not trace or step // self.every != last[1] // self.every \
                or (end_name != "running" and step != last[1]):
            last = self._last = (trace, step, self.frame(sim, trace, state_name, end_name,
                                                         torque_nm))
        return last[2]

    def frame(self, sim: SimView, trace: list[tuple[float, float]], state_name: str,
              end_name: str, torque_nm: float) -> npt.NDArray[np.uint8]:
        from PIL import ImageDraw  # PIL loads when a frame is drawn, not with the env

        img = self.background.copy()
        d = ImageDraw.Draw(img)
        x_m, v = float(sim.position_m), float(sim.speed_mps)
        obs = sim.obs
        # locomotive
        lx, ly, lang = self.plan_point(x_m)
        self._box(d, lx, ly, lang, 18, 10, LOCO)
        # obstacle on the plan and the profile
        if obs[O_ACTIVE] > 0.0:
            opos = float(obs[O_POS])
            ox, oy, oang = self.plan_point(opos)
            if int(obs[O_KIND]) == KIND_LEADING:
                self._box(d, ox, oy, oang, 16, 9, OBSTACLE)
            else:
                d.regular_polygon((ox, oy, 8), 3, fill=OBSTACLE)
            if 0.0 <= opos <= self.length:
                xo = self._px(opos)
                d.line([(xo, PROFILE[1]), (xo, PROFILE[3])], fill=OBSTACLE, width=1)
        # speed trace
        if len(trace) >= 2:
            arr = np.asarray(trace)
            left, top, right, bottom = PROFILE
            xs = left + (right - left) * np.clip(arr[:, 0], 0.0, self.length) / self.length
            vs = np.clip(arr[:, 1], -0.1 * self.vmax, self.vmax)
            ys = bottom - (bottom - top) * vs / self.vmax
            # one point per pixel column is enough
            keep = np.concatenate([[True], np.abs(np.diff(np.round(xs))) > 0, [True]])[:-1]
            keep[-1] = True
            pts = np.stack([xs[keep], ys[keep]], axis=1).ravel().tolist()
            d.line(pts, fill=SPEED, width=2)
        d.ellipse([self._px(min(max(x_m, 0), self.length)) - 3, self._py(v) - 3,
                   self._px(min(max(x_m, 0), self.length)) + 3, self._py(v) + 3], fill=SPEED)
        # gauge: speed against the current limit
        sec = sim.loco.track_array
        i = int(np.clip(np.searchsorted(sec["start"], x_m, side="right") - 1, 0, len(sec) - 1))
        limit = float(sec[i]["limit"])
        left, top, right, bottom = GAUGE
        full = self.vmax
        d.rectangle([left, top, right, bottom], outline=STRAIGHT)
        frac = min(max(abs(v) / full, 0.0), 1.0)
        if frac > 0.0:
            d.rectangle([left, top, left + (right - left) * frac, bottom],
                        fill=OVER if abs(v) > limit else SPEED)
        xl = left + (right - left) * limit / full
        d.line([(xl, top - 5), (xl, bottom + 5)], fill=LIMIT, width=3)
        d.text((left - 4, (top + bottom) / 2), "v", fill=TEXT, font=self.font, anchor="rm")
        d.text((xl, top - 6), f"limit {limit:.2f}", fill=TEXT, font=self.small, anchor="mb")
        gap = obs[O_POS] - x_m if obs[O_ACTIVE] > 0.0 else math.inf
        gap_text = f"{gap:6.2f} m" if math.isfinite(gap) else "  none"
        line1 = (f"t {sim.time_s:6.2f} s   x {x_m:7.2f} m   v {v:5.2f} m/s   "
                 f"torque {torque_nm:+6.0f} Nm   gap {gap_text}   mu0 {sim.mu0:.2f}")
        line2 = f"state {state_name}   scenario {sim.scenario_kind}" + (
            f"   end: {end_name}" if end_name != "running" else "")
        d.text((left, bottom + 6), line1, fill=TEXT, font=self.font)
        d.text((left, bottom + 20), line2, fill=TEXT, font=self.font)
        return np.asarray(img, dtype=np.uint8).copy()

    @staticmethod
    def _box(d: PIL.ImageDraw.ImageDraw, x: float, y: float, ang: float, length: float,
             width: float, colour: tuple[int, int, int]) -> None:
        c, s = math.cos(ang), math.sin(ang)
        hl, hw = length / 2, width / 2
        pts = [(x + c * a - s * b, y + s * a + c * b)
               for a, b in ((-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw))]
        d.polygon(pts, fill=colour, outline=TEXT)
