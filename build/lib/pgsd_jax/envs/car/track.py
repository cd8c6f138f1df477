"""The desired trajectory: an irregular figure eight as a periodic spline of time.

Built once, in numpy/scipy, outside jit:

1. a periodic cubic spline p(u) through the control points (the path; u is the chord length);
2. a speed profile along it, v = v_small + (v_big - v_small) * sigmoid(x / blend): the loop at
   x > 0 is driven at ``speeds[0]``, the loop at x < 0 at ``speeds[1]``, the change is smooth
   around the crossing at x = 0;
3. time along the path, t(u) = int |p'(u)| / v du, rescaled by a factor within dt / (2 T) of 1
   so that one lap is a whole number P of control steps;
4. a periodic cubic spline in time through p(u(t)) at fine time samples: the desired pose and
   velocities as smooth functions of time, tabulated at the control steps:

       xy* (P, 2), v* = d xy*/dt (P, 2), heading psi* = atan2(v*_y, v*_x) (P,), yaw rate
       omega* = (v_x a_y - v_y a_x) / |v|^2 (P,).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

# Samples per lap for arc length and the time reparametrisation (accurate far beyond plotting).
_FINE = 20000


class Track(NamedTuple):
    """The reference at control steps 0..P-1 (numpy, float64): xy (P, 2), v (P, 2) m/s,
    psi (P,) rad (unwrapped), omega (P,) rad/s; dt the control period (s); length (m)."""

    xy: np.ndarray
    v: np.ndarray
    psi: np.ndarray
    omega: np.ndarray
    dt: float
    length: float


def check_points(points) -> np.ndarray:
    """The control points as an (N, 2) float array; ValueError unless N >= 4 and consecutive
    points differ."""
    try:
        pts = np.asarray(points, np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"env.points: expected (N, 2) numbers: {err}") from None
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"env.points: expected shape (N, 2), got {pts.shape}")
    if pts.shape[0] < 4:
        raise ValueError(
            f"env.points: expected at least 4 control points for a periodic spline, "
            f"got {pts.shape[0]}"
        )
    if not np.all(np.isfinite(pts)):
        raise ValueError("env.points: expected finite coordinates")
    gaps = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
    if np.any(gaps < 1e-6):
        raise ValueError(f"env.points: consecutive points coincide at index {int(gaps.argmin())}")
    return pts


def path_spline(points) -> CubicSpline:
    """Periodic cubic spline p(u) through the N control points and back to the first, u the
    chord length (which keeps unevenly spaced points from making the curvature ripple)."""
    pts = check_points(points)
    closed = np.vstack([pts, pts[:1]])
    u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    return CubicSpline(u, closed, bc_type="periodic")


def speed_at(xy: np.ndarray, speeds, blend: float) -> np.ndarray:
    """Desired speed at positions xy (..., 2): speeds[0] where x >> blend, speeds[1] where
    x << -blend, a logistic blend between."""
    w = 0.5 * (1.0 + np.tanh(xy[..., 0] / (2.0 * blend)))  # = sigmoid(x / blend)
    return speeds[1] + (speeds[0] - speeds[1]) * w


def build_track(points, speeds, blend: float, dt: float) -> Track:
    """The reference tables (see the module docstring). speeds: (v_big, v_small) > 0, m/s;
    blend > 0, m; dt > 0, s."""
    if len(speeds) != 2 or min(speeds) <= 0 or not np.all(np.isfinite(speeds)):
        raise ValueError(f"env.speeds: expected two speeds > 0 (m/s), got {tuple(speeds)}")
    if not blend > 0:
        raise ValueError(f"env.blend: expected > 0 (m), got {blend}")
    path = path_spline(points)
    n = path.x[-1]
    u = np.linspace(0.0, n, _FINE * 8 + 1)
    p, dp = path(u), path(u, 1)
    # Time along the path: dt/du = |p'(u)| / v(p(u)), integrated by the trapezoidal rule.
    rate = np.linalg.norm(dp, axis=1) / speed_at(p, speeds, blend)
    t = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(u))])
    length = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    steps = max(4, int(round(t[-1] / dt)))
    t *= steps * dt / t[-1]  # a whole number of control steps per lap
    # The desired position as a periodic spline of time, through fine samples of p(u(t)).
    t_fine = np.linspace(0.0, steps * dt, _FINE + 1)
    xy_fine = path(np.interp(t_fine, t, u))
    xy_fine[-1] = xy_fine[0]
    of_time = CubicSpline(t_fine, xy_fine, bc_type="periodic")
    tk = np.arange(steps) * dt
    xy, v, a = of_time(tk), of_time(tk, 1), of_time(tk, 2)
    psi = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
    omega = (v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.sum(v**2, axis=1)
    return Track(xy, v, psi, omega, float(dt), length)


def figure_eight(
    big=(1.4, 1.75),
    small=(1.0, 1.3),
    squash: float = 0.9,
    lift: float = 0.15,
    smooth: float = 0.35,
    n: int = 32,
) -> np.ndarray:
    """Control points of an irregular figure eight crossing at the origin. (n, 2), mm rounded.

    The outline: straights from the origin tangent to a loop of radius big[0] centred at
    (big[1], 0) (squashed in y by ``squash``), driven clockwise, and to a loop of radius
    small[0] centred at (-small[1], lift), counter-clockwise. Its curvature jumps where straight
    meets arc, so the outline is smoothed (a periodic Gaussian of ``smooth`` metres along it)
    before n points are taken at equal arc length.
    """
    ds = 0.01
    (r1, c1), (r2, c2) = big, small
    a1, a2 = np.arccos(r1 / c1), np.arccos(r2 / np.hypot(c2, lift))
    t1 = np.arange(np.pi - a1, -(np.pi - a1), -ds / r1)
    t2 = np.arange(a2, 2 * np.pi - a2, ds / r2) + np.arctan2(-lift, c2)
    loop1 = np.stack([c1 + r1 * np.cos(t1), squash * r1 * np.sin(t1)], axis=1)
    loop2 = np.stack([-c2 + r2 * np.cos(t2), lift + r2 * np.sin(t2)], axis=1)

    def line(p, q):  # from p towards q, q excluded
        k = max(2, int(np.linalg.norm(q - p) / ds))
        return p + (q - p) * np.linspace(0.0, 1.0, k, endpoint=False)[:, None]

    o = np.zeros(2)
    outline = np.concatenate(
        [line(o, loop1[0]), loop1, line(loop1[-1], o)[1:], line(o, loop2[0]), loop2,
         line(loop2[-1], o)[1:]]
    )  # fmt: skip
    outline = gaussian_filter1d(outline, smooth / ds, axis=0, mode="wrap")
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(outline, axis=0), axis=1))])
    at = np.linspace(0.0, arc[-1], n, endpoint=False)
    pts = np.stack([np.interp(at, arc, outline[:, i]) for i in range(2)], axis=1)
    return np.round(pts, 3)
