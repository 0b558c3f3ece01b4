"""Fixed controllers for a plant never seen: per-axis loop shaping from the plant's own FRD (preset "auto").

Per axis ``i`` only the diagonal element ``P_ii`` (with the loop delay) is used. The controller is
the structure of paper Fig. 2 without the disturbance observer::

    PID (tamed D) -> phase lead -> low-pass -> notch(es)

shaped as follows, for a crossover ``f_c``:

- the PID's derivative part is a lead with its zero at ``f_c / lead_beta`` and its pole at
  ``lead_beta f_c``; its integral zero sits at ``f_c / integral_ratio``;
- a second-order low-pass at ``lowpass_ratio f_c`` rolls off the loop above the crossover;
- a phase lead centred at ``f_c`` (unit gain there) is sized from the measured phase of
  ``P_ii C`` at ``f_c`` so that the loop has exactly ``phase_margin_deg`` at ``f_c``;
- ``kp`` is solved so that ``|P_ii C| = 1`` at ``f_c`` (the plant's own gain there, read from
  the FRD by log-log interpolation);
- lightly damped resonances of ``P_ii`` (peaks above the local trend of ``|P_ii|``) that make the
  loop miss the gain margin or enter the margin circle (paper eqs. 2-3) get a notch, and the
  lead and gain are solved again with the notch in place.

Without a given ``target_crossover_hz`` the crossover is the highest one, on a log-spaced set of
candidates, whose tuned loop keeps every requirement: the phase margin at every gain crossover,
the gain margin at every phase crossover above ``f_c`` (the delay and the resonances set it),
the margin circle with ``circle_clearance_min`` of room, and a controller that the sample rate can
implement (:meth:`AxisController.check_sample_rate`). The margins are those seen on the FRD's
grid: a resonance beyond the grid's last frequency cannot be seen or notched.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.ndimage import median_filter
from scipy.signal import find_peaks

from casapeak.controllers.axis import AxisController, ControllerSet
from casapeak.controllers.blocks import MIN_SAMPLES_PER_PERIOD, PID, LowPass, Notch, PhaseLead
from casapeak.exceptions import DimensionError, InfeasibleError, SpecificationError
from casapeak.loop import LOOP_DELAY_S
from casapeak.margins import circle, loop_margins

__all__ = ["AutoTuneSettings", "AutoTuneResult", "Resonance", "auto_tune", "find_resonances", "upper_gain_margin_db",
           "circle_clearance", "plant_type", "structure_at", "PLANT_TYPES", "STRUCTURES"]

logger = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class AutoTuneSettings:
    """What :func:`auto_tune` aims for, validated on construction.

    Attributes
    ----------
    target_crossover_hz : float or None
        Gain crossover of every axis, Hz; ``None`` chooses per axis the highest crossover that
        keeps all requirements below.
    phase_margin_deg : float
        Phase margin at the crossover, deg (the phase lead is sized for it). 45 deg puts the
        loop well outside the paper's 4 dB / 20 deg circle.
    gain_margin_db : float
        Least gain (increase) margin at phase crossovers above the crossover, dB.
    circle_gm_db, circle_pm_deg : float
        The design's margin circle (paper eqs. 2-3) every unfiltered loop must clear.
    circle_clearance_min : float
        Required ``min |L + sigma| - r_m`` (distance in the Nyquist plane) on the grid.
    sample_rate_hz : float
        The controllers must be discretisable at this rate, Hz.
    min_samples_per_period : float
        Samples per period of the controllers' highest characteristic frequency.
    lead_beta : float
        PID lead: zero at ``f_c / lead_beta``, derivative pole at ``lead_beta f_c`` (> 1).
    integral_ratio : float
        PID integral zero at ``f_c / integral_ratio`` (0 disables the integral action).
    lowpass_ratio : float
        Second-order low-pass at ``lowpass_ratio f_c`` (0 disables it).
    lowpass_damping : float
    max_phase_lead_deg : float
        Largest phase lead the added lead block may give (< 90 deg).
    resonance_prominence_db : float
        A resonance is a peak of ``|P_ii|`` at least this far above its local trend, dB.
    resonance_damping_max : float
        ... whose half-power width gives a damping ratio of at most this ("lightly damped").
    notch_zeta_pole : float
        Width of a notch (damping of its poles).
    notch_zeta_zero_min : float
        Least damping of a notch's zeros; a notch's zeros take the resonance's damping (so the
        notch's depth matches the peak) but not below this.
    max_notches : int
        Per axis.
    crossover_candidates : int
        Number of log-spaced candidates when the crossover is chosen.
    loop_delay_s : float
        The loop delay already in ``P`` (ZOH + computation), s; used only to bound the chosen
        crossover.
    max_crossover_delay_rad : float
        A chosen crossover keeps ``2 pi f_c loop_delay_s`` (the phase the delay takes at the
        crossover, rad) at most this. The delay is the one limit no lead can buy back over a
        band, and the phase lead grows with it: 0.05 rad (2.9 deg) keeps the loop's phase
        margin within a degree or two when the delay grows by a sample.
    """

    # One field per requirement (documented above): a list of settings, alike only in its shape.
    target_crossover_hz: float | None = None
    phase_margin_deg: float = 45.0
    gain_margin_db: float = 8.0
    circle_gm_db: float = 4.0
    circle_pm_deg: float = 20.0
    circle_clearance_min: float = 0.05
    sample_rate_hz: float = 10_000.0
    min_samples_per_period: float = MIN_SAMPLES_PER_PERIOD
    lead_beta: float = 3.0
    integral_ratio: float = 8.0
    lowpass_ratio: float = 8.0
    lowpass_damping: float = 0.7
    max_phase_lead_deg: float = 60.0
    resonance_prominence_db: float = 3.0
    resonance_damping_max: float = 0.1
    notch_zeta_pole: float = 0.25
    notch_zeta_zero_min: float = 0.01
    max_notches: int = 4
    crossover_candidates: int = 60
    loop_delay_s: float = LOOP_DELAY_S
    max_crossover_delay_rad: float = 0.05

    def __post_init__(self):
        problems = []

        def positive(name, allow_zero=False):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and (
                v >= 0 if allow_zero else v > 0)
            if not ok:
                problems.append(f"{name} must be a finite number {'>= 0' if allow_zero else '> 0'}; got {v!r}")
            return ok

        if self.target_crossover_hz is not None:
            positive("target_crossover_hz")
        if positive("phase_margin_deg") and not self.phase_margin_deg < 90:
            problems.append(f"phase_margin_deg must be in (0, 90) deg; got {self.phase_margin_deg!r}")
        positive("gain_margin_db")
        for name in ("sample_rate_hz", "min_samples_per_period", "lowpass_damping", "notch_zeta_pole",
                     "resonance_damping_max"):
            positive(name)
        for name in ("circle_clearance_min", "integral_ratio", "lowpass_ratio", "notch_zeta_zero_min",
                     "resonance_prominence_db", "loop_delay_s", "max_crossover_delay_rad"):
            positive(name, allow_zero=True)
        if positive("lead_beta") and not self.lead_beta > 1:
            problems.append(f"lead_beta must be > 1 (zero below, pole above the crossover); got {self.lead_beta!r}")
        if positive("max_phase_lead_deg") and not self.max_phase_lead_deg < 90:
            problems.append(f"max_phase_lead_deg must be in (0, 90) deg; got {self.max_phase_lead_deg!r}")
        if not (isinstance(self.notch_zeta_zero_min, (int, float)) and isinstance(self.notch_zeta_pole, (int, float))
                and self.notch_zeta_zero_min < self.notch_zeta_pole):
            problems.append(f"notch_zeta_zero_min ({self.notch_zeta_zero_min!r}) must be below notch_zeta_pole "
                            f"({self.notch_zeta_pole!r}): a notch, not a peak")
        for name, least in (("max_notches", 0), ("crossover_candidates", 2)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= least):
                problems.append(f"{name} must be an integer >= {least}; got {v!r}")
        if not problems:
            try:
                circle(self.circle_gm_db, self.circle_pm_deg)
            except SpecificationError as err:
                problems.append(str(err))
        if problems:
            raise SpecificationError("AutoTuneSettings: " + "; ".join(problems))

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Resonance:
    """A lightly damped peak of ``|P_ii|`` (:func:`find_resonances`).

    Attributes
    ----------
    freq_hz : float
        Frequency of the peak, Hz.
    damping : float
        Damping ratio estimated from the peak's half-power width (dimensionless).
    prominence_db : float
        Height of the peak above the local trend of ``|P_ii|``, dB.
    """

    freq_hz: float
    damping: float
    prominence_db: float


@dataclass
class AutoTuneResult:
    """What :func:`auto_tune` built.

    Attributes
    ----------
    controllers : ControllerSet
        Keyed by the plant's output names, in their order.
    axes : dict axis -> dict
        ``crossover_hz``, ``phase_margin_deg``, ``gain_margin_db`` (least margin at phase
        crossovers above the crossover), ``gain_reduction_margin_db`` (below it; ``inf`` without
        one), ``circle_clearance``, ``notches_hz``, ``resonances_hz``, ``phase_lead_deg``,
        ``target_crossover_hz``, ``crossover_chosen`` (True when chosen from the plant) and
        ``plant`` (``gain_at_crossover``, ``phase_at_crossover_deg``, ``fitted_mass``: the
        ``m`` of ``1/(m s^2)`` with the same gain at the crossover, in input units per
        (output unit s^-2)).
    settings : AutoTuneSettings
    """

    controllers: ControllerSet
    axes: dict
    settings: AutoTuneSettings = field(repr=False)

    def table(self) -> str:
        """One line per axis: crossover, PM, GM, circle clearance, notches."""
        rows = ["axis        f_c[Hz]  PM[deg]  GM[dB]  circle  notches[Hz]"]
        for a, r in self.axes.items():
            notches = ", ".join(f"{f:.0f}" for f in r["notches_hz"]) or "-"
            rows.append(f"{a:10s} {r['crossover_hz']:8.2f} {r['phase_margin_deg']:8.2f} {r['gain_margin_db']:7.2f} "
                        f"{r['circle_clearance']:7.3f}  {notches}")
        return "\n".join(rows)


# --- loop measures -------------------------------------------------------------------------------
def upper_gain_margin_db(margins, crossover_hz: float) -> float:
    """Least gain margin (dB) over the phase crossovers above ``crossover_hz``; ``inf`` without one.

    Parameters
    ----------
    margins : casapeak.margins.Margins
        The loop's margins (:func:`casapeak.margins.loop_margins`).
    crossover_hz : float
        The gain crossover, Hz; phase crossovers at or below it are not counted.
    """
    gm = margins.gain_margins_db[margins.phase_crossovers_hz > crossover_hz]
    return float(np.min(gm)) if gm.size else math.inf


def _lower_gain_margin_db(margins, crossover_hz: float) -> float:
    gm = margins.gain_margins_db[margins.phase_crossovers_hz < crossover_hz]
    return float(np.min(-gm)) if gm.size else math.inf


def circle_clearance(L, gm_db: float, pm_deg: float) -> np.ndarray:
    """``|L + sigma| - r_m`` per frequency (paper eq. 20 with ``F = 1``); > 0 outside the circle.

    Parameters
    ----------
    L : array_like of complex, shape (n_freq,)
        The loop's response ``P_ii C_i`` on a frequency grid.
    gm_db, pm_deg : float
        The margin circle's gain margin (dB) and phase margin (deg), paper eqs. (2)-(3).
    """
    sigma, r_m = circle(gm_db, pm_deg)
    return np.abs(np.asarray(L) + sigma) - r_m


# --- the plant -----------------------------------------------------------------------------------
def find_resonances(h, omega, prominence_db: float = 3.0, damping_max: float = 0.1) -> list[Resonance]:
    """Lightly damped resonances of a SISO response: peaks of ``|h|`` above its local trend.

    The trend is a running median of ``log |h|`` over a factor 1.5 in frequency (a lightly
    damped peak is much narrower, so the median follows the rigid-body or spring line under
    it); the damping comes from the half-power width of the peak, ``zeta ~ (f2 - f1) / (2 f_r)``,
    bounded below by the grid spacing.

    Parameters
    ----------
    h : array_like of complex, shape (n_freq,)
    omega : array_like, shape (n_freq,)
        rad/s, strictly increasing.
    prominence_db, damping_max : float
        Least height above the trend (dB) and largest damping ratio kept.

    Returns
    -------
    list of Resonance, by frequency
    """
    h = np.asarray(h, dtype=complex)
    w = np.asarray(omega, dtype=float)
    x = np.log(w)
    step = float(np.median(np.diff(x))) if w.size > 1 else 1.0
    win = max(5, int(round(math.log(1.5) / step)) | 1)
    y = np.log(np.abs(h))
    resid = y - median_filter(y, size=win, mode="nearest")
    height = prominence_db * math.log(10.0) / 20.0
    peaks, _ = find_peaks(resid, height=height)
    out = []
    half = 0.5 * math.log(2.0)
    for k in peaks:
        lo = k
        while lo > 0 and resid[lo] > resid[k] - half:
            lo -= 1
        hi = k
        while hi < resid.size - 1 and resid[hi] > resid[k] - half:
            hi += 1
        zeta = max((w[hi] - w[lo]) / (2.0 * w[k]), step / 2.0)
        if zeta <= damping_max:
            out.append(Resonance(float(w[k] / TWO_PI), float(zeta), float(resid[k] * 20.0 / math.log(10.0))))
    return out


def _at(h, omega, w0: float) -> complex:
    """``h(j w0)`` by log-log interpolation of magnitude and unwrapped phase (exact for power laws)."""
    x = np.log(omega)
    mag = np.interp(math.log(w0), x, np.log(np.abs(h)))
    ph = np.interp(math.log(w0), x, np.unwrap(np.angle(h)))
    return complex(np.exp(mag + 1j * ph))


#: What the plant's phase at the grid's lowest frequency says it is: ``-90 n`` deg for ``n``
#: integrations (a lightly damped mode above that frequency leaves the phase there near it).
PLANT_TYPES = {0: "a stable type-0 plant (a static gain at low frequency: springs, a current loop, a "
                  "stable state-space model)",
               1: "an integrating plant (type 1, 1/(J s) at low frequency: a speed driven by a force or torque)",
               2: "a rigid body (type 2, 1/(m s^2) at low frequency), with its flexible modes"}

#: Controller structures by the slope of ``|P_ii|``'s trend at the crossover (dB/decade):
#: about -40 (a mass line) PID + lead, about -20 PI, about 0 a pure integral action; every one with
#: the low-pass and the notches.
STRUCTURES = {"PID": "PID + lead + low-pass (+ notches)", "PI": "PI + low-pass (+ notches)",
              "I": "I + low-pass (+ notches)"}


def plant_type(h, omega, delay_s: float = 0.0) -> tuple[int | None, float]:
    """The plant's type from its phase at the lowest grid frequency: ``(n, phase_deg)``.

    ``n`` integrations give ``-90 n`` deg there (``n`` = 0, 1, 2); anything else (a
    differentiating response, +90 deg) gives ``None``.

    Parameters
    ----------
    h : array_like of complex, shape (n_freq,)
        The axis's ``P_ii`` on ``omega``.
    omega : array_like, shape (n_freq,)
        rad/s, increasing.
    delay_s : float
        The loop delay included in ``h``, s; its phase is put back before the type is read.
    """
    h0 = complex(np.asarray(h)[0]) * complex(np.exp(1j * float(np.asarray(omega)[0]) * delay_s))
    phase = math.degrees(np.angle(h0))
    n = int(round((-phase % 360.0) / 90.0)) % 4
    return (n if n in PLANT_TYPES else None), phase


def _trend(h, omega):
    """Running median of ``log |h|`` over a factor 1.5 in frequency (the resonances taken out)."""
    x = np.log(np.asarray(omega, dtype=float))
    step = float(np.median(np.diff(x))) if x.size > 1 else 1.0
    win = max(5, int(round(math.log(1.5) / step)) | 1)
    return median_filter(np.log(np.abs(h)), size=win, mode="nearest")


def structure_at(h, omega, fc: float, trend=None) -> tuple[str | None, float]:
    """The structure (a key of :data:`STRUCTURES`) for a crossover at ``fc`` Hz, and the slope there.

    The slope is that of the trend of ``log |h|`` (a running median, so a resonance does not count)
    over a factor 1.5 around ``fc``, in decades of magnitude per decade (``-2`` for a mass line).
    ``None`` where the trend rises (slope above +0.5): no integrating controller crosses there.

    Parameters
    ----------
    h : array_like of complex, shape (n_freq,)
    omega : array_like, shape (n_freq,)
        rad/s, increasing.
    fc : float
        The crossover, Hz.
    trend : ndarray, optional
        The running median of ``log |h|`` on ``omega`` (computed when not given).
    """
    y = _trend(h, omega) if trend is None else trend
    x = np.log(np.asarray(omega, dtype=float))
    w = TWO_PI * fc
    lo, hi = math.log(w / math.sqrt(1.5)), math.log(w * math.sqrt(1.5))
    lo, hi = max(lo, x[0]), min(hi, x[-1])
    slope = float((np.interp(hi, x, y) - np.interp(lo, x, y)) / (hi - lo)) if hi > lo else 0.0
    if slope <= -1.5:
        return "PID", slope
    if slope <= -0.5:
        return "PI", slope
    if slope <= 0.5:
        return "I", slope
    return None, slope


# --- one axis ------------------------------------------------------------------------------------
def _controller(name, fc, h, omega, notches, s: AutoTuneSettings, structure: str = "PID"):
    """The axis controller crossing over at ``fc`` with ``phase_margin_deg`` there (or more, where the
    structure gives more without a lead); ``None`` when the phase lead it needs exceeds
    ``max_phase_lead_deg``. ``structure``: ``"PID"`` (tamed derivative), ``"PI"`` or ``"I"`` (see
    :data:`STRUCTURES`). Returns (controller, lead_deg, P(j wc))."""
    wc = TWO_PI * fc
    beta = s.lead_beta
    if structure == "PID":
        kd_per_kp = beta / wc - 1.0 / (beta * wc)  # zero at wc/beta, pole at beta wc
        ki_per_kp = wc / s.integral_ratio if s.integral_ratio > 0 else 0.0
        pid1 = PID(1.0, ki_per_kp, kd_per_kp, beta * fc)
    elif structure == "PI":
        # the integral zero at fc / integral_ratio, as the PID's; no derivative on a plant already at -90 deg
        kd_per_kp, ki_per_kp = 0.0, wc / max(s.integral_ratio, 1.0)
        pid1 = PID(1.0, ki_per_kp)
    else:
        # a pure integrator on a flat plant: the loop falls at -20 dB/decade through the crossover
        kd_per_kp, ki_per_kp = 0.0, 1.0
        pid1 = PID(0.0, 1.0)
    post = []
    if s.lowpass_ratio > 0:
        post.append(LowPass(s.lowpass_ratio * fc, 2, s.lowpass_damping))
    post.extend(notches)
    p_c = _at(h, omega, wc)
    w = np.array([wc])
    c1 = complex(pid1.frequency_response(w)[0] * np.prod([b.frequency_response(w)[0] for b in post]))
    pm0 = (math.degrees(np.angle(p_c * c1)) % 360.0) - 180.0  # phase margin without the lead, [-180, 180)
    lead = s.phase_margin_deg - pm0
    blocks_lead = []
    if lead > s.max_phase_lead_deg:
        return None, lead, p_c
    if lead >= 0.5:
        blocks_lead = [PhaseLead(fc, lead)]
    # the lead has unit gain at its centre: one gain factor alone sets |L(j wc)| = 1
    k = 1.0 / abs(p_c * c1)
    pid = PID(pid1.kp * k, ki_per_kp * k, kd_per_kp * k, beta * fc if kd_per_kp > 0 else None)
    return AxisController(name, [pid, *blocks_lead, *post]), max(lead, 0.0), p_c


def _evaluate(ctrl, h, omega, fc, s: AutoTuneSettings):
    L = h * ctrl.frequency_response(omega)
    m = loop_margins(L, omega)
    clear = circle_clearance(L, s.circle_gm_db, s.circle_pm_deg)
    gm_up = upper_gain_margin_db(m, fc * 0.999)
    return L, m, clear, gm_up


def _violations(m, clear, gm_up, fc, omega, s: AutoTuneSettings) -> tuple[list[str], list[float]]:
    """What the loop misses, and the frequencies (Hz, above the crossover) where it misses them."""
    problems, where = [], []
    f = omega / TWO_PI
    bad_pm = np.abs(m.phase_margins_deg) < s.phase_margin_deg - 1.0
    for fg, pm in zip(m.gain_crossovers_hz[bad_pm], m.phase_margins_deg[bad_pm]):
        problems.append(f"PM {pm:.1f} deg at the gain crossover {fg:.4g} Hz")
        where.append(float(fg))
    above = m.phase_crossovers_hz > fc * 0.999
    for fp, gm in zip(m.phase_crossovers_hz[above], m.gain_margins_db[above]):
        if gm < s.gain_margin_db:
            problems.append(f"GM {gm:.2f} dB at the phase crossover {fp:.4g} Hz")
            where.append(float(fp))
    bad = clear < s.circle_clearance_min
    if np.any(bad):
        k = int(np.argmin(clear))
        problems.append(f"circle clearance {clear[k]:.3f} at {f[k]:.4g} Hz (needs >= {s.circle_clearance_min:g})")
        # every separate stretch inside the circle names its own frequency
        idx = np.nonzero(bad)[0]
        for run in np.split(idx, np.nonzero(np.diff(idx) > 1)[0] + 1):
            where.append(float(f[run[np.argmin(clear[run])]]))
    return problems, where


def _tune_at(name, fc, h, omega, resonances, s: AutoTuneSettings, trend=None):
    """Tune one axis at crossover ``fc``; returns (controller, info) or (None, reason)."""
    structure, slope = structure_at(h, omega, fc, trend)
    if structure is None:
        return None, (f"the plant's magnitude rises at {fc:.4g} Hz ({20 * slope:+.0f} dB/decade): no PI or PID "
                      "crossing fits there")
    notches: list[Notch] = []
    for _ in range(s.max_notches + 1):
        ctrl, lead, p_c = _controller(name, fc, h, omega, notches, s, structure)
        if ctrl is None:
            return None, f"needs {lead:.1f} deg of phase lead at {fc:.4g} Hz (max_phase_lead_deg " \
                         f"{s.max_phase_lead_deg:g})"
        try:
            ctrl.check_sample_rate(s.sample_rate_hz, s.min_samples_per_period)
        except (SpecificationError, ValueError) as err:
            return None, str(err)
        L, m, clear, gm_up = _evaluate(ctrl, h, omega, fc, s)
        problems, where = _violations(m, clear, gm_up, fc, omega, s)
        if not problems:
            return ctrl, dict(margins=m, clear=clear, gm_up=gm_up, lead=lead, p_c=p_c, notches=notches,
                              structure=structure, slope_at_crossover=slope)
        # a miss above the crossover near a lightly damped resonance gets a notch there
        have = {n.freq_hz for n in notches}
        new = []
        for fw in where:
            if fw <= 1.2 * fc:
                continue
            near = [r for r in resonances if abs(math.log(r.freq_hz / fw)) < math.log(1.3) and r.freq_hz not in have
                    and r.freq_hz > 1.2 * fc]
            if near:
                r = min(near, key=lambda r: abs(math.log(r.freq_hz / fw)))
                if r.freq_hz not in {n.freq_hz for n in new}:
                    new.append(Notch(r.freq_hz, max(min(r.damping, 0.5 * s.notch_zeta_pole), s.notch_zeta_zero_min),
                                     s.notch_zeta_pole))
        if not new or len(notches) + len(new) > s.max_notches:
            return None, "; ".join(problems)
        notches = sorted(notches + new, key=lambda n: n.freq_hz)
    return None, "; ".join(problems)


def _tune_axis(name, h, omega, s: AutoTuneSettings):
    f = omega / TWO_PI
    kind, phase0 = plant_type(h, omega, s.loop_delay_s)
    if kind is None:
        raise InfeasibleError(
            f"axis {name!r}: the plant's phase at {f[0]:.4g} Hz is {phase0:+.0f} deg, not 0, -90 or -180 deg "
            "(a static gain, an integrator or a rigid body): a differentiating response (a speed or an acceleration "
            "against a spring?) that no PI or PID with integral action fits; pair this input with a position "
            "output (casapeak init --pair IN:OUT), or give the controllers (controllers.preset = 'coefficients')")
    resonances = find_resonances(h, omega, s.resonance_prominence_db, s.resonance_damping_max)
    trend = _trend(h, omega)
    if s.target_crossover_hz is not None:
        fc = float(s.target_crossover_hz)
        if not (f[0] < fc < f[-1]):
            raise SpecificationError(f"axis {name!r}: target_crossover_hz {fc:g} Hz is outside the FRD's grid "
                                     f"[{f[0]:.4g}, {f[-1]:.4g}] Hz")
        ctrl, info = _tune_at(name, fc, h, omega, resonances, s, trend)
        if ctrl is None:
            raise InfeasibleError(f"axis {name!r}: at the target crossover {fc:g} Hz the auto-tuned loop misses its "
                                  f"requirements: {info}; lower target_crossover_hz, or ask for smaller margins")
        info.update(plant_type=kind, low_frequency_phase_deg=phase0)
        return ctrl, info, fc, False, resonances
    # candidates: the integral zero above the grid's start, the phase crossover (~3 f_c) inside it
    lo = f[0] * max(2.0, s.integral_ratio / 2.0)
    hi = f[-1] / 3.0
    if s.lowpass_ratio > 0:
        hi = min(hi, s.sample_rate_hz / (s.min_samples_per_period * s.lowpass_ratio))
    hi = min(hi, s.sample_rate_hz / (s.min_samples_per_period * s.lead_beta))
    if s.loop_delay_s > 0 and s.max_crossover_delay_rad > 0:
        hi = min(hi, s.max_crossover_delay_rad / (TWO_PI * s.loop_delay_s))
    if not hi > lo:
        raise SpecificationError(f"axis {name!r}: no crossover candidates: the grid [{f[0]:.4g}, {f[-1]:.4g}] Hz and "
                                 f"sample rate {s.sample_rate_hz:g} Hz leave [{lo:.4g}, {hi:.4g}] Hz")
    best, reasons = None, []
    for fc in np.geomspace(lo, hi, s.crossover_candidates):
        ctrl, info = _tune_at(name, float(fc), h, omega, resonances, s, trend)
        if ctrl is not None:
            best = (ctrl, info, float(fc))
        else:
            reasons.append((float(fc), info))
            if best is not None:
                break  # the highest crossover of the first feasible range
    if best is None:
        fc, why = reasons[len(reasons) // 2]
        raise InfeasibleError(f"axis {name!r}: no crossover in [{lo:.4g}, {hi:.4g}] Hz meets PM "
                              f"{s.phase_margin_deg:g} deg, GM {s.gain_margin_db:g} dB and the "
                              f"{s.circle_gm_db:g} dB / {s.circle_pm_deg:g} deg circle; e.g. at {fc:.4g} Hz: {why}. "
                              "Ask for smaller margins, allow more phase lead or more notches, or give "
                              "target_crossover_hz")
    best[1]["plant_type"] = kind
    best[1]["low_frequency_phase_deg"] = phase0
    return best[0], best[1], best[2], True, resonances


def auto_tune(P, settings: AutoTuneSettings | None = None) -> AutoTuneResult:
    """Tune one fixed controller per axis from the diagonal of the plant FRD.

    Parameters
    ----------
    P : casapeak.frd.FRD, n x n
        The plant on the design grid, including the loop delay (ZOH + computation, e.g.
        ``FRD.from_state_space(..., input_delay_s=casapeak.loop.LOOP_DELAY_S)``). Axis ``i``
        pairs input ``i`` with output ``i``; the controllers are named after ``P.outputs``.
    settings : AutoTuneSettings, optional

    Returns
    -------
    AutoTuneResult

    Raises
    ------
    DimensionError
        ``P`` is not square.
    InfeasibleError
        An axis has no crossover meeting the requirements (the message names the axis, what it
        misses and where).
    """
    s = AutoTuneSettings() if settings is None else settings
    if not isinstance(s, AutoTuneSettings):
        raise SpecificationError(f"auto_tune: settings must be AutoTuneSettings; got {type(s).__name__}")
    if not (hasattr(P, "response") and hasattr(P, "omega")):
        raise DimensionError(f"auto_tune: P must be a casapeak FRD; got {type(P).__name__}")
    n_out, n_in = P.shape
    if n_out != n_in:
        raise DimensionError(f"auto_tune: P must be square (one input per output); got {n_out}x{n_in}")
    omega = P.omega
    controllers, axes, failures = {}, {}, []
    for i, name in enumerate(P.outputs):
        h = P.response[i, i]
        if np.any(h == 0):
            failures.append(f"axis {name!r}: P[{i}, {i}] is zero at some frequency; no loop to shape")
            continue
        try:
            ctrl, info, fc, chosen, resonances = _tune_axis(name, h, omega, s)
        except InfeasibleError as err:
            failures.append(str(err))
            continue
        m = info["margins"]
        wc = TWO_PI * fc
        controllers[name] = ctrl
        axes[name] = {
            "crossover_hz": float(m.crossover_hz),
            "target_crossover_hz": fc,
            "crossover_chosen": chosen,
            "phase_margin_deg": float(m.phase_margin_deg),
            "gain_margin_db": float(info["gm_up"]),
            "gain_reduction_margin_db": _lower_gain_margin_db(m, fc * 0.999),
            "circle_clearance": float(np.min(info["clear"])),
            "notches_hz": [n.freq_hz for n in info["notches"]],
            "resonances_hz": [r.freq_hz for r in resonances],
            "phase_lead_deg": float(info["lead"]),
            "plant_type": int(info["plant_type"]),
            "plant_type_text": PLANT_TYPES[info["plant_type"]],
            "low_frequency_phase_deg": float(info["low_frequency_phase_deg"]),
            "structure": info["structure"],
            "slope_at_crossover_db_per_decade": 20.0 * float(info["slope_at_crossover"]),
            "plant": {"gain_at_crossover": abs(info["p_c"]),
                      "phase_at_crossover_deg": math.degrees(np.angle(info["p_c"])),
                      "fitted_mass": 1.0 / (abs(info["p_c"]) * wc * wc)},
        }
        logger.info("auto-tuned axis %s: f_c %.3g Hz, PM %.1f deg, GM %.2f dB, notches %s", name,
                    m.crossover_hz, m.phase_margin_deg, info["gm_up"], axes[name]["notches_hz"])
    if failures:
        raise InfeasibleError("auto_tune: " + "\n".join(failures))
    return AutoTuneResult(ControllerSet(controllers, tuple(P.outputs)), axes, s)
