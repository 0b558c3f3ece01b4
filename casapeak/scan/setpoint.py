"""The scan setpoint: rest, accelerate, scan at constant velocity, decelerate, rest.

The profile is built from segments of constant jerk and integrated in closed form (a cubic in
time per segment), so position, velocity and acceleration are exact at every sample and the
constant-velocity part is exactly constant. With ``jerk_m_s3=None`` the acceleration switches
instantly (a trapezoidal velocity profile); with a jerk limit the acceleration ramps (an
S-curve), which excites the loop less.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from casapeak.exceptions import ExperimentError

__all__ = ["ScanSetpoint", "STAGE_AXES"]

#: Axis order of the stage (paper): the setpoint moves one of them, the others stay at zero.
STAGE_AXES = ("x", "y", "theta_z", "z", "theta_x", "theta_y")


@dataclass(frozen=True)
class ScanSetpoint:
    """A single constant-velocity scan along one axis.

    Parameters
    ----------
    velocity_m_s : float
        Scan velocity, m/s (rad/s for a rotation axis). Paper: 0.2 m/s.
    scan_length_m : float
        Length travelled at constant velocity, m. The acceleration and deceleration distances
        come on top (see :attr:`travel_m`).
    accel_m_s2 : float
        Peak acceleration, m/s^2.
    jerk_m_s3 : float or None
        Jerk limit, m/s^3; ``None`` switches the acceleration instantly.
    axis : str
        The scanned axis (an output name of the plant, e.g. ``'x'``).
    start_m : float
        Position at rest before the scan, m.
    dwell_before_s, dwell_after_s : float
        Time at rest before the acceleration and after the stop, s (lets the loop settle).
    settle_s : float
        Time after the end of the acceleration that is left out of the constant-velocity
        window (the loop's transient from the acceleration), s. The defaults (0.3 m at 0.2 m/s,
        0.15 s) leave a 1.35 s window, exactly 9 periods of the 6.67 Hz cogging of a 30 mm pitch,
        so the cogging line and its harmonics fall on FFT bins (no scalloping loss).

    Raises
    ------
    ExperimentError
        If velocity, length or acceleration is not a finite number > 0, the jerk limit is not
        ``None`` or > 0, a dwell or ``settle_s`` is negative, ``start_m`` is not finite (all listed
        at once); if the jerk limit is too low to reach ``accel_m_s2`` before ``velocity_m_s``
        (needs ``jerk_m_s3 >= accel_m_s2**2 / velocity_m_s``); or if ``settle_s`` is not shorter
        than the constant-velocity time ``scan_length_m / velocity_m_s``.
    """

    velocity_m_s: float = 0.2
    scan_length_m: float = 0.3
    accel_m_s2: float = 5.0
    jerk_m_s3: float | None = None
    axis: str = "x"
    start_m: float = 0.0
    dwell_before_s: float = 0.05
    dwell_after_s: float = 0.05
    settle_s: float = 0.15

    def __post_init__(self):
        problems = []
        for name in ("velocity_m_s", "scan_length_m", "accel_m_s2"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                problems.append(f"{name} must be a finite number > 0; got {value!r}")
        if self.jerk_m_s3 is not None and not (math.isfinite(self.jerk_m_s3) and self.jerk_m_s3 > 0):
            problems.append(f"jerk_m_s3 must be None or a finite number > 0; got {self.jerk_m_s3!r}")
        for name in ("dwell_before_s", "dwell_after_s", "settle_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                problems.append(f"{name} must be a finite number >= 0 s; got {value!r}")
        if not math.isfinite(self.start_m):
            problems.append(f"start_m must be finite; got {self.start_m!r}")
        if problems:
            raise ExperimentError("invalid scan setpoint: " + "; ".join(problems))
        if self.jerk_m_s3 is not None and self.velocity_m_s < self.accel_m_s2 ** 2 / self.jerk_m_s3:
            raise ExperimentError(
                f"jerk limit {self.jerk_m_s3:g} m/s^3 is too low to reach {self.accel_m_s2:g} m/s^2 before "
                f"{self.velocity_m_s:g} m/s; need jerk_m_s3 >= accel^2/velocity = "
                f"{self.accel_m_s2 ** 2 / self.velocity_m_s:g} m/s^3, or lower accel_m_s2")
        cv_s = self.scan_length_m / self.velocity_m_s
        if self.settle_s >= cv_s:
            raise ExperimentError(
                f"settle_s = {self.settle_s:g} s leaves nothing of the {cv_s:g} s at constant velocity; "
                f"lengthen scan_length_m or shorten settle_s")

    # --- segments -------------------------------------------------------------------------
    def _segments(self):
        """List of (duration_s, accel_at_start_m_s2 or None (continuous), jerk_m_s3)."""
        a, v = self.accel_m_s2, self.velocity_m_s
        if self.jerk_m_s3 is None:
            ramp = [(v / a, a, 0.0)]
            brake = [(v / a, -a, 0.0)]
        else:
            tj = a / self.jerk_m_s3
            ta = v / a - tj
            ramp = [(tj, None, self.jerk_m_s3), (ta, None, 0.0), (tj, None, -self.jerk_m_s3)]
            brake = [(tj, None, -self.jerk_m_s3), (ta, None, 0.0), (tj, None, self.jerk_m_s3)]
        return ([(self.dwell_before_s, 0.0, 0.0)] + ramp + [(self.scan_length_m / v, 0.0, 0.0)]
                + brake + [(self.dwell_after_s, 0.0, 0.0)])

    @property
    def duration_s(self) -> float:
        """Total duration of the setpoint, s."""
        return float(sum(seg[0] for seg in self._segments()))

    @property
    def accel_time_s(self) -> float:
        """Duration of the acceleration (and of the deceleration), s."""
        return self.velocity_m_s / self.accel_m_s2 + (0.0 if self.jerk_m_s3 is None
                                                      else self.accel_m_s2 / self.jerk_m_s3)

    @property
    def travel_m(self) -> float:
        """Total distance travelled (acceleration + scan + deceleration), m."""
        # Symmetric ramp: the distance while accelerating is v * t_accel / 2 for both profiles.
        return self.scan_length_m + self.velocity_m_s * self.accel_time_s

    @property
    def positions_reached_m(self) -> tuple[float, float]:
        """Smallest and largest position of the setpoint, m."""
        return (min(self.start_m, self.start_m + self.travel_m), max(self.start_m, self.start_m + self.travel_m))

    @property
    def constant_velocity_interval_s(self) -> tuple[float, float]:
        """Start and end of the constant-velocity phase of the setpoint, s (settling not removed)."""
        t0 = self.dwell_before_s + self.accel_time_s
        return (t0, t0 + self.scan_length_m / self.velocity_m_s)

    @property
    def constant_velocity_window_s(self) -> tuple[float, float]:
        """The analysis window: constant-velocity phase minus ``settle_s`` at its start, s."""
        t0, t1 = self.constant_velocity_interval_s
        return (t0 + self.settle_s, t1)

    # --- evaluation -----------------------------------------------------------------------
    def profile(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (m), velocity (m/s) and acceleration (m/s^2) at the times ``t_s`` (1-D, s).

        Exact: each constant-jerk segment is integrated in closed form. Times past the end
        stay at the final rest position (before 0, at ``start_m``).

        Parameters
        ----------
        t_s : array_like
            Sample times, s (any shape; the profile's time starts at 0).

        Returns
        -------
        position, velocity, acceleration : ndarray
            Arrays of the shape of ``t_s``: m, m/s and m/s^2 (rad, rad/s, rad/s^2 on a rotation axis).
        """
        t = np.asarray(t_s, dtype=float)
        pos = np.full(t.shape, self.start_m)
        vel = np.zeros(t.shape)
        acc = np.zeros(t.shape)
        p0, v0, a0, t_start = self.start_m, 0.0, 0.0, 0.0
        for duration, a_set, jerk in self._segments():
            if a_set is not None:
                a0 = a_set
            t_end = t_start + duration
            sel = (t >= t_start) & (t < t_end)
            tau = t[sel] - t_start
            pos[sel] = p0 + v0 * tau + a0 * tau ** 2 / 2 + jerk * tau ** 3 / 6
            vel[sel] = v0 + a0 * tau + jerk * tau ** 2 / 2
            acc[sel] = a0 + jerk * tau
            p0 = p0 + v0 * duration + a0 * duration ** 2 / 2 + jerk * duration ** 3 / 6
            v0 = v0 + a0 * duration + jerk * duration ** 2 / 2
            a0 = a0 + jerk * duration
            t_start = t_end
        after = t >= t_start
        pos[after] = p0
        # Round-off of the closed form leaves |v0| ~ 1e-16 at the end; the rest is exact zero.
        return pos, vel, acc

    def to_dict(self) -> dict:
        """The setpoint's fields as a plain dict (``ScanSetpoint(**d)`` rebuilds it)."""
        return asdict(self)
