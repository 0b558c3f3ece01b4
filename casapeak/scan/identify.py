"""Sweep identification of the plant FRD in closed loop, the experiment an engineer runs on the machine.

Design (Pintelon & Schoukens, *System Identification: A Frequency Domain Approach*, ch. 2-3):

- **Excitation**: a periodic random-phase multisine added at the plant input (the command),
  in closed loop because the rigid-body plant drifts away open loop. The period is
  ``N = sample_rate_hz / resolution_hz`` samples; the excited frequencies are FFT bins of that
  period (``f_k = k resolution_hz``), phases uniform on [0, 2 pi) from the seeded generator.
  Periodic excitation on bins means no leakage and no window: the DFT of each period is exact
  in steady state. Amplitudes (see :func:`design_multisine`): the intended spectrum *at the plant
  input* is flat up to ``knee_hz`` and rises as ``f`` above it (against the sensor noise at high
  frequency), scaled to the requested RMS; with a linearised loop (Model Exchange) the added
  excitation is divided by the input sensitivity ``|T_ur|`` so the plant input really gets that
  spectrum (in closed loop the controller cancels most of a flat excitation at low frequency,
  where the floor vibration then swamps it, biasing the estimate towards ``-1/C``), and bins
  whose own-axis output would exceed ``max_output_per_bin`` are lowered (the cogging
  nonlinearity). Each experiment fades in over the first half of its transient span.
- **Experiments**: one per input (input j excited, the others not), each of
  ``transient_periods`` discarded periods (the loop settles from the previous experiment)
  and ``periods`` measured ones, run back to back in one simulation.
- **Estimate**: per experiment, input and output spectra at the bins averaged over the
  measured periods; stacked over the experiments they give ``Y = P U`` per bin with square
  ``U`` (n_in x n_in), so ``P = Y U^-1`` (the multivariable ratio of averaged spectra; since
  ``U`` holds the measured plant inputs, this is the closed-loop "indirect" estimate
  ``P = (Y R^-1)(U R^-1)^-1``, consistent because the noise is not periodic and averages out).
- **Noise**: ``P_p = Y_p U_p^-1`` per period; the standard deviation over periods divided by
  ``sqrt(periods)`` is the standard error of the averaged estimate, per element and bin.

What is measured: the *command* the controller writes (controller output + excitation) and the
*measured* outputs (with sensor noise), both sampled at ``sample_rate_hz``. The FRD therefore
includes the zero-order hold and the computation delay, ``P_meas(e^{jwT}) = z^-d P_zoh(z)``,
which is what the controller sees; :func:`sampled_plant_frd` gives the same quantity from a
linear model for the cross-check, and :meth:`IdentificationResult.frd_without_loop_delay`
removes the equivalent delay ``(d + 1/2) T`` for use with ``casapeak.loop.LOOP_DELAY_S``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg

from casapeak.exceptions import DataError, DimensionError, ExperimentError
from casapeak.frd import FRD, check_grid
from casapeak.loop import zoh
from casapeak.provenance import package_versions
from casapeak.scan.simulate import SCAN_PACKAGES, ClosedLoopSimulator, mass_feedforward, seeded_noise

__all__ = ["MultisineDesign", "design_multisine", "excitation_stream", "sampled_plant_frd", "compare_frd",
           "IdentificationResult", "identify_frd"]


# --- excitation design --------------------------------------------------------------------
# The numpydoc layout of a record class; its fields are the excitation's own.
@dataclass(frozen=True)
class MultisineDesign:
    """A periodic random-phase multisine per input.

    Attributes
    ----------
    sample_rate_hz : float
    period_samples : int
        Samples per period ``N``; the frequency resolution is ``sample_rate_hz / N``.
    bins : (n_bins,) int
        Excited DFT bins of the period (frequency ``bins * sample_rate_hz / N``).
    input_amplitudes : (n_inputs, n_bins) float
        Intended peak amplitude of each sine at the plant input (the command), N or N m:
        ``c_j max(1, f / knee_hz)``, scaled so that the command's RMS is ``rms[j]``.
    amplitudes : (n_inputs, n_bins) float
        Peak amplitude of each sine of the added excitation ``r``. With a linearised loop this is
        ``input_amplitudes / |T_ur,jj|`` (``T_ur``: excitation -> command, the input sensitivity),
        so the command gets the intended spectrum; otherwise equal to ``input_amplitudes``.
    phases_rad : (n_inputs, n_bins)
    transient_periods, periods : int
    knee_hz : float
    compensated : bool
        True once ``amplitudes`` are compensated by the input sensitivity (:meth:`compensate`).
    max_output_per_bin : list of float or None
        Per input, the cap on the excited output's amplitude per bin (m or rad) where
        :meth:`capped` lowered bins; None where no bin was lowered.
    """

    sample_rate_hz: float
    period_samples: int
    bins: np.ndarray
    input_amplitudes: np.ndarray
    amplitudes: np.ndarray
    phases_rad: np.ndarray
    transient_periods: int
    periods: int
    knee_hz: float
    compensated: bool = False
    max_output_per_bin: list | None = None

    @property
    def freq_hz(self) -> np.ndarray:
        return self.bins * self.sample_rate_hz / self.period_samples

    @property
    def omega(self) -> np.ndarray:
        return 2 * np.pi * self.freq_hz

    @property
    def rms(self) -> np.ndarray:
        """RMS of the intended plant input per input (n_inputs,)."""
        return np.sqrt(np.sum(self.input_amplitudes ** 2, axis=1) / 2)

    @property
    def samples_per_experiment(self) -> int:
        return self.period_samples * (self.transient_periods + self.periods)

    def period_signal(self, j: int) -> np.ndarray:
        """One period of input ``j``'s excitation, ``(N,)``, by inverse FFT (exact on the bins).

        Parameters
        ----------
        j : int
            Index of the excited input.
        """
        spec = np.zeros(self.period_samples // 2 + 1, dtype=complex)
        spec[self.bins] = self.amplitudes[j] * np.exp(1j * self.phases_rad[j]) * self.period_samples / 2
        return np.fft.irfft(spec, n=self.period_samples)

    def compensate(self, input_sensitivity: np.ndarray) -> "MultisineDesign":
        """A copy whose excitation is ``input_amplitudes / |input_sensitivity|``.

        Parameters
        ----------
        input_sensitivity : ndarray of complex, shape (n_inputs, n_bins)
            ``T_ur,jj`` on the bins: excitation of input ``j`` -> its command, from the linearised loop.
        """
        mag = np.abs(np.asarray(input_sensitivity))
        if mag.shape != self.amplitudes.shape or not np.all(np.isfinite(mag)) or np.any(mag <= 0):
            raise DataError("input sensitivity for the excitation must be finite, non-zero, shape (n_inputs, n_bins)")
        return MultisineDesign(self.sample_rate_hz, self.period_samples, self.bins, self.input_amplitudes,
                               self.input_amplitudes / mag, self.phases_rad, self.transient_periods, self.periods,
                               self.knee_hz, True, self.max_output_per_bin)

    def capped(self, output_response: np.ndarray, max_amplitude: np.ndarray) -> "MultisineDesign":
        """A copy whose bins are scaled down where ``|output_response| amplitudes`` exceeds ``max_amplitude``.

        Parameters
        ----------
        output_response : ndarray of complex, shape (n_inputs, n_bins)
            Excitation -> the excited axis's own output, on the bins (output units per input unit).
        max_amplitude : array_like, shape (n_inputs,)
            Largest output amplitude allowed per bin, m or rad.
        """
        y = np.abs(np.asarray(output_response)) * self.amplitudes
        factor = np.minimum(1.0, np.asarray(max_amplitude, dtype=float)[:, None] / np.maximum(y, 1e-300))
        return MultisineDesign(self.sample_rate_hz, self.period_samples, self.bins, self.input_amplitudes * factor,
                               self.amplitudes * factor, self.phases_rad, self.transient_periods, self.periods,
                               self.knee_hz, self.compensated, self.max_output_per_bin
                               if np.all(factor == 1.0) else [float(v) for v in max_amplitude])

    def to_dict(self) -> dict:
        return {"kind": "random-phase multisine on DFT bins, one experiment per input",
                "max_output_per_bin": self.max_output_per_bin,
                "sample_rate_hz": self.sample_rate_hz, "period_samples": self.period_samples,
                "resolution_hz": self.sample_rate_hz / self.period_samples,
                "band_hz": [float(self.freq_hz[0]), float(self.freq_hz[-1])], "n_bins": int(self.bins.size),
                "input_rms": self.rms.tolist(), "knee_hz": self.knee_hz,
                "input_spectrum": "peak amplitude per bin c_j max(1, f / knee_hz) at the plant input",
                "compensated_by_input_sensitivity": self.compensated,
                "transient_periods": self.transient_periods, "periods": self.periods}


def design_multisine(n_inputs: int, sample_rate_hz: float, band_hz=(1.0, 500.0), resolution_hz: float = 1.0,
                     rms=1.0, periods: int = 3, transient_periods: int = 1, omega=None, knee_hz: float = 50.0,
                     rng: np.random.Generator | None = None) -> MultisineDesign:
    """Choose period, bins, amplitudes and phases.

    The plant-input spectrum is flat up to ``knee_hz`` and rises in proportion to frequency
    above it: a double-integrator plant then gives an output falling only as ``1/f`` there, so
    the sensor noise does not swamp the highest bins, while the low bins, where the loop
    suppresses everything, keep the amplitude they need against the floor vibration.
    Parameters
    ----------
    n_inputs : int
        Number of excited inputs (one experiment each).
    sample_rate_hz : float
        The loop's sample rate, Hz.
    band_hz : (float, float)
        Excited band, Hz (below the Nyquist frequency).
    resolution_hz : float
        Bin spacing, Hz; it must divide ``sample_rate_hz`` into whole samples per period.
    rms : float or array_like, shape (n_inputs,)
        RMS of each input's multisine at the plant input, in the input's units (N or N m).
    periods : int
        Measured periods per experiment (>= 2: the noise estimate needs their variation).
    transient_periods : int
        Periods run first and discarded (the loop's transient).
    omega : array_like, optional
        Wanted frequencies, rad/s; when given it replaces ``band_hz``: each frequency is rounded
        to the nearest bin of the period and duplicates are merged (the result is on the bins,
        not on ``omega``).
    knee_hz : float
        Corner of the plant-input spectrum, Hz.
    rng : numpy.random.Generator, optional
        Draws the phases (default: a generator seeded with 0).
    """
    fs = float(sample_rate_hz)
    n_period = fs / float(resolution_hz)
    if not (resolution_hz > 0 and abs(n_period - round(n_period)) < 1e-9 * n_period):
        raise ExperimentError(f"resolution_hz must divide the sample rate into whole samples; {fs:g} Hz / "
                              f"{resolution_hz:g} Hz = {n_period:g} samples per period")
    n_period = int(round(n_period))
    nyq_bin = n_period // 2
    if omega is not None:
        w = check_grid(omega)
        bins = np.unique(np.round(w / (2 * np.pi) / resolution_hz).astype(int))
    else:
        lo, hi = (float(b) for b in band_hz)
        if not (0 < lo <= hi):
            raise ExperimentError(f"band_hz must be (low, high) with 0 < low <= high; got {band_hz}")
        bins = np.arange(int(math.ceil(lo / resolution_hz - 1e-9)), int(math.floor(hi / resolution_hz + 1e-9)) + 1)
    if bins.size == 0 or bins[0] < 1:
        raise ExperimentError(f"no excitable bin: the band must contain a multiple of resolution_hz = "
                              f"{resolution_hz:g} "
                              f"Hz above 0; got band {band_hz if omega is None else 'from omega'}")
    if bins[-1] >= nyq_bin:
        raise ExperimentError(f"the band reaches {bins[-1] * resolution_hz:g} Hz, at or above the Nyquist frequency "
                              f"{fs / 2:g} Hz; lower its upper end")
    if int(periods) != periods or periods < 2:
        raise ExperimentError(f"periods must be an integer >= 2 (the noise estimate needs the period-to-period "
                              f"variation); got {periods!r}")
    if int(transient_periods) != transient_periods or transient_periods < 0:
        raise ExperimentError(f"transient_periods must be an integer >= 0; got {transient_periods!r}")
    rms_arr = np.broadcast_to(np.asarray(rms, dtype=float), (n_inputs,)).copy()
    if not np.all(np.isfinite(rms_arr)) or np.any(rms_arr <= 0):
        raise ExperimentError(f"excitation rms must be finite and > 0 for every input; got {rms_arr.tolist()}")
    if not (math.isfinite(knee_hz) and knee_hz > 0):
        raise ExperimentError(f"knee_hz must be a finite frequency > 0 Hz; got {knee_hz!r}")
    shape = np.maximum(1.0, bins * resolution_hz / knee_hz)
    scale = rms_arr / math.sqrt(float(np.sum(shape ** 2)) / 2)
    amps = scale[:, None] * shape[None, :]
    rng = rng if rng is not None else np.random.default_rng(0)
    phases = rng.uniform(0.0, 2 * np.pi, size=(n_inputs, bins.size))
    return MultisineDesign(fs, n_period, bins, amps, amps.copy(), phases, int(transient_periods), int(periods),
                           float(knee_hz))


def excitation_stream(seed: int | None) -> np.random.Generator:
    """The generator of the multisine phases: child 2 of ``SeedSequence(seed)`` (0, 1 are the noise).

    Parameters
    ----------
    seed : int or None
        The experiment's seed (None: fresh entropy, not reproducible).
    """
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])


# --- linear reference ---------------------------------------------------------------------
def sampled_plant_frd(A, B, C, D, omega, sample_rate_hz: float, delay_samples: int = 0,
                      inputs=None, outputs=None, metadata=None) -> FRD:
    """FRD of a continuous plant behind a zero-order hold and sampler, with a delay of whole samples.

    ``z^-d (C (zI - A_d)^-1 B_d + D)`` at ``z = exp(j omega / fs)`` with ``A_d = e^{A T}``,
    ``B_d = int_0^T e^{A s} ds B`` (exact ZOH, by the matrix exponential of the augmented matrix).
    This is the response from the sampled command to the sampled output of the digital loop.

    Parameters
    ----------
    A, B, C, D : array_like
        The continuous plant, shapes (n, n), (n, m), (p, n), (p, m); time in s.
    omega : array_like, shape (n_freq,)
        Frequencies, rad/s, strictly increasing.
    sample_rate_hz : float
        Sample rate ``fs = 1 / T`` of the hold and sampler, Hz.
    delay_samples : int
        Whole samples of computation delay ``d``.
    inputs, outputs, metadata : optional
        Names and metadata of the FRD (as :class:`casapeak.frd.FRD` takes them).
    """
    A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (A, B, C, D))
    n, m = B.shape
    w = check_grid(omega)
    T = 1.0 / float(sample_rate_hz)
    Ad, Bd = zoh((A, B, C, D), sample_rate_hz)[:2]
    z = np.exp(1j * w * T)
    X = np.linalg.solve(z[:, None, None] * np.eye(n)[None] - Ad[None],
                        np.broadcast_to(Bd.astype(complex), (z.size, n, m)))
    resp = np.moveaxis(C @ X, 0, -1) + D[:, :, None]
    resp *= z[None, None, :] ** (-int(delay_samples))
    return FRD(w, resp, inputs, outputs, metadata)


def compare_frd(measured: FRD, reference: FRD, f_range_hz=(1.0, 300.0), mag_tol=0.01, phase_tol_deg=1.0) -> dict:
    """Agreement per element: max relative magnitude error and max phase error in a band.

    Returns ``{(out, in): {'max_mag_error': ..., 'max_phase_error_deg': ..., 'worst_mag_hz': ...,
    'worst_phase_hz': ..., 'first_over_tol_hz': f or None, 'ok': bool}}``; the reference is
    interpolated onto nothing: both FRDs must be on the same grid.

    Parameters
    ----------
    measured, reference : FRD
        Same shape, same grid (omega in rad/s).
    f_range_hz : (float, float)
        The band compared, Hz.
    mag_tol : float
        Tolerated relative magnitude error ``||a| / |b| - 1|``.
    phase_tol_deg : float
        Tolerated phase error, deg.
    """
    if measured.shape != reference.shape:
        raise DimensionError(f"compare_frd: shapes differ, {measured.shape} vs {reference.shape}")
    if measured.n_freq != reference.n_freq or not np.allclose(measured.omega, reference.omega, rtol=1e-12):
        raise DimensionError("compare_frd: both FRDs must be on the same frequency grid")
    f = measured.freq_hz
    sel = (f >= f_range_hz[0] - 1e-9) & (f <= f_range_hz[1] + 1e-9)
    if not sel.any():
        raise DimensionError(f"compare_frd: no frequency of the grid lies in {f_range_hz} Hz")
    square = measured.shape[0] == measured.shape[1]
    out = {}
    for i, yo in enumerate(measured.outputs):
        for j, ui in enumerate(measured.inputs):
            a, b = measured.response[i, j, sel], reference.response[i, j, sel]
            mag = np.abs(np.abs(a) / np.abs(b) - 1.0)
            ph = np.degrees(np.abs(np.angle(a / b)))
            over = np.nonzero((mag > mag_tol) | (ph > phase_tol_deg))[0]
            entry = {"max_mag_error": float(mag.max()), "max_phase_error_deg": float(ph.max()),
                     "worst_mag_hz": float(f[sel][np.argmax(mag)]),
                     "worst_phase_hz": float(f[sel][np.argmax(ph)]),
                     "first_over_tol_hz": float(f[sel][over[0]]) if over.size else None,
                     "ok": bool(over.size == 0)}
            if square:
                # Error relative to the column's diagonal element, the scale the Gershgorin bands use.
                col = np.abs(a - b) / np.abs(reference.response[j, j, sel])
                entry["max_error_rel_diagonal"] = float(col.max())
            out[(yo, ui)] = entry
    return out


# --- result -------------------------------------------------------------------------------
@dataclass
class IdentificationResult:
    """Measured plant FRD and what it rests on.

    Attributes
    ----------
    frd : FRD
        ``(n_outputs, n_inputs)`` on the excited bins; includes ZOH and computation delay.
    noise_std : (n_out, n_in, n_bins) float
        Standard error of each element of ``frd`` from the period-to-period variation.
    design : MultisineDesign
    metadata : dict
    """

    frd: FRD
    noise_std: np.ndarray
    design: MultisineDesign
    metadata: dict = field(default_factory=dict)

    @property
    def relative_noise(self) -> np.ndarray:
        """``noise_std / |P|`` per element and bin."""
        return self.noise_std / np.maximum(np.abs(self.frd.response), 1e-300)

    def frd_without_loop_delay(self) -> FRD:
        """The FRD with the equivalent loop delay ``(d + 1/2) / fs`` removed (approximately the
        continuous plant, for use with ``casapeak.loop.LOOP_DELAY_S`` as in the linearised route)."""
        tau = (self.metadata["delay_samples"] + 0.5) / self.metadata["sample_rate_hz"]
        return FRD(self.frd.omega, self.frd.response * np.exp(1j * self.frd.omega * tau)[None, None, :],
                   self.frd.inputs, self.frd.outputs, dict(self.frd.metadata, loop_delay_removed_s=tau))


def _stage_default_rms(sim: ClosedLoopSimulator, accel_rms_m_s2: float, angular_accel_rms_rad_s2: float
                       ) -> np.ndarray:
    """Per-input RMS ``mass * accel_rms`` (``J * angular_accel_rms`` on ``theta_*`` axes) from the FMU's
    ``mass_kg`` / ``J.._kg_m2`` parameters; 1 N where the FMU has none."""
    out = []
    for a in sim.axes:
        m = mass_feedforward(sim.plant, a, None)
        acc = angular_accel_rms_rad_s2 if a.startswith("theta") else accel_rms_m_s2
        out.append(m * acc if m > 0 else 1.0)
    return np.array(out)


def identify_frd(fmu_path, controllers, omega=None, *, band_hz=(1.0, 500.0), resolution_hz: float = 1.0,
                 periods: int = 3, transient_periods: int = 1, amplitude=None, accel_rms_m_s2: float = 0.4,
                 angular_accel_rms_rad_s2: float = 2.0, knee_hz: float = 50.0,
                 max_output_per_bin=(20e-6, 1e-4),
                 seed: int | None = 0, sample_rate_hz: float = 10_000.0, delay_samples: int = 1,
                 inputs: Sequence[str] | None = None, axes: Sequence[str] | None = None,
                 actuators: Mapping[str, str] | None = None, floor_vibration="auto", sensor_noise=True,
                 parameters: Mapping[str, float] | None = None, filters=None, kind: str = "auto",
                 stroke: Mapping[str, float] | None = None, progress: bool = True,
                 engine: str | None = None) -> IdentificationResult:
    """Identify the plant FRD from a closed-loop multisine experiment on the FMU.

    Parameters
    ----------
    fmu_path : path
        Model Exchange or Co-Simulation FMU (FMI 2.0 or 3.0).
    controllers : ControllerSet or mapping axis -> controller
        The fixed controllers that hold the loop during the experiment.
    omega : 1-D array, optional
        Wanted frequencies, rad/s; rounded to the bins of the period (see :func:`design_multisine`).
    band_hz, resolution_hz : (float, float), float
        Excited band and bin spacing, Hz (period = 1 / resolution_hz).
    periods, transient_periods : int
        Measured and discarded periods per experiment.
    amplitude : float or mapping axis -> float, optional
        RMS of each input's multisine (N or N m). Default: ``mass * accel_rms_m_s2`` from the FMU's
        ``mass_kg``/``J.._kg_m2`` parameters (1 N without them).
    accel_rms_m_s2, angular_accel_rms_rad_s2 : float
        RMS acceleration the default amplitude aims for on translations (m/s^2) and rotations
        (rad/s^2).
    knee_hz : float
        Corner of the plant-input spectrum (flat below, rising as f above).
    max_output_per_bin : float, (translation, rotation) or mapping axis -> float, optional
        Largest amplitude per bin of the excited axis's own output (m or rad), enforced on the
        linearised loop by lowering those bins. Default (20 um, 100 urad): keeps x within a small
        fraction of the 30 mm cogging pitch near its 1.2 Hz cogging-stiffness mode, where the
        cogging's quadratic term would otherwise bias the lowest bins by a few %. None: no cap.
    seed : int or None
        Seeds the phases (stream 2) and the noise (streams 0, 1).
    sample_rate_hz : float
        The loop's sample rate, Hz.
    delay_samples : int
        Computation delay of the loop, whole samples.
    inputs : sequence of str, optional
        Axes whose actuators are excited (default: all loop axes; the FRD has these columns).
    axes, actuators, stroke, floor_vibration, sensor_noise, parameters, filters, kind :
        As in :func:`casapeak.scan.run_scan`; ``floor_vibration='auto'`` switches it on when the FMU
        has the stage's floor inputs.
    progress : bool
        Progress bar over the simulated samples (shown on a terminal only).
    engine : str, optional
        The sample loop's engine (:class:`casapeak.scan.ClosedLoopSimulator`); the metadata's
        ``engine`` says which ran.

    Raises
    ------
    ExperimentError
        Excitation that would drive an axis out of its stroke (predicted from the linearised
        loop before simulating, Model Exchange; or seen during the run), bad design values.
    InstabilityError
        Unstable sampled closed loop.
    """
    t_setup = time.perf_counter()
    sim = ClosedLoopSimulator(fmu_path, controllers, axes=axes, actuators=actuators, sample_rate_hz=sample_rate_hz,
                              delay_samples=delay_samples, parameters=parameters, filters=filters, kind=kind,
                              stroke=stroke, engine=engine)
    try:
        loop_axes = list(sim.axes)
        exc_axes = list(inputs) if inputs is not None else loop_axes
        bad = [a for a in exc_axes if a not in loop_axes]
        if bad or len(set(exc_axes)) != len(exc_axes):
            raise ExperimentError(f"inputs must be distinct loop axes {loop_axes}; got {exc_axes}")
        stability = sim.check_stability()
        rms = _excitation_rms(sim, exc_axes, amplitude, accel_rms_m_s2, angular_accel_rms_rad_s2)
        design = design_multisine(len(exc_axes), sim.sample_rate_hz, band_hz=band_hz, resolution_hz=resolution_hz,
                                  rms=rms, periods=periods, transient_periods=transient_periods, omega=omega,
                                  knee_hz=knee_hz, rng=excitation_stream(seed))
        design = _shaped_to_the_loop(sim, design, exc_axes, max_output_per_bin)
        n = design.samples_per_experiment * len(exc_axes)
        excitation = _excitation_records(design, [loop_axes.index(a) for a in exc_axes], len(loop_axes))
        exo, noise, floor_vibration, sensor_noise = seeded_noise(sim, n, seed, floor_vibration, sensor_noise)
        reference = np.repeat(sim.initial_outputs[:, None], n, axis=1)
        setup_s = time.perf_counter() - t_setup
        rec = sim.run(n, reference=reference, feedforward=excitation, exogenous=exo, sensor_noise=noise,
                      progress=progress, description="multisine identification")
    finally:
        sim.close()
    t_est = time.perf_counter()
    est, noise_std = _estimate_frd(rec, design, loop_axes, exc_axes)
    estimate_s = time.perf_counter() - t_est
    meta = {"kind": "closed-loop multisine identification", "fmu": str(Path(fmu_path).resolve()),
            "fmu_sha256": sim.plant.sha256, "fmu_interface": sim.plant.kind, "fmi_version": sim.plant.fmi_version,
            "sample_rate_hz": sim.sample_rate_hz, "delay_samples": sim.delay_samples, "seed": seed,
            "includes": "zero-order hold and the computation delay (command -> measured output)",
            "parameters": dict(sim.plant.parameters), "actuators": {a: sim.actuators[a] for a in exc_axes},
            "design": design.to_dict(), "stability": stability,
            "floor_vibration": None if not floor_vibration else {"rms_m_s2": floor_vibration.rms_m_s2,
                                                                 "band_hz": list(floor_vibration.band_hz)},
            "sensor_noise_rms": None if not sensor_noise else dict(zip(sim.axes,
                                                                       sensor_noise.levels(sim.axes).tolist())),
            "engine": sim.engine_info, "simulated_s": n / sim.sample_rate_hz, "wall_s": rec.wall_s, "setup_s": setup_s,
            "estimate_s": estimate_s, "versions": package_versions(SCAN_PACKAGES)}
    frd = FRD(design.omega, est, inputs=[sim.actuators[a] for a in exc_axes], outputs=loop_axes,
              metadata={"source": "identify_frd", "fmu_sha256": sim.plant.sha256,
                        "sample_rate_hz": sim.sample_rate_hz, "delay_samples": sim.delay_samples,
                        "includes_zoh_and_delay": True, "seed": seed})
    return IdentificationResult(frd=frd, noise_std=noise_std, design=design, metadata=meta)


# --- the steps of identify_frd -----------------------------------------------------------------
def _excitation_rms(sim, exc_axes: list[str], amplitude, accel_rms_m_s2, angular_accel_rms_rad_s2):
    """The multisine RMS per excited axis: the stage's default levels, one per axis from a mapping
    (ExperimentError unless it names exactly the excited axes), or one number for all."""
    loop_axes = list(sim.axes)
    if amplitude is None:
        rms_all = _stage_default_rms(sim, accel_rms_m_s2, angular_accel_rms_rad_s2)
        return np.array([rms_all[loop_axes.index(a)] for a in exc_axes])
    if isinstance(amplitude, Mapping):
        unknown = sorted(set(amplitude) - set(exc_axes))
        if unknown or set(amplitude) != set(exc_axes):
            raise ExperimentError(f"amplitude must give one RMS per excited axis {exc_axes}; got {dict(amplitude)}")
        return np.array([float(amplitude[a]) for a in exc_axes])
    return float(amplitude)


def _shaped_to_the_loop(sim, design: MultisineDesign, exc_axes: list[str], max_output_per_bin) -> MultisineDesign:
    """The design compensated by the linearised loop's command response, capped per bin at the
    outputs (``max_output_per_bin``), and checked against the stroke: ExperimentError when an
    excitation would move an axis beyond it (the linearised closed loop's predicted peak). A plant
    without a linear model keeps the design as it is."""
    loop_axes = list(sim.axes)
    responses = _closed_loop_responses(sim, design.omega)
    if responses is None:
        return design
    T_y, T_u = responses
    cols = [loop_axes.index(a) for a in exc_axes]
    design = design.compensate(np.stack([T_u[c, c, :] for c in cols]))
    if max_output_per_bin is not None:
        caps = _per_axis(max_output_per_bin, exc_axes, "max_output_per_bin")
        design = design.capped(np.stack([T_y[c, c, :] for c in cols]), caps)
    predicted = _predict_peaks(sim, design, exc_axes, T_y)
    if predicted is not None:
        room = np.maximum(sim.stroke - np.abs(sim.initial_outputs), 1e-300)
        ratio = predicted / room[:, None]
        if np.any(ratio > 1.0):
            i, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
            raise ExperimentError(
                f"excitation of {exc_axes[j]!r} with {design.rms[j]:.4g} rms would move {loop_axes[i]!r} by up to "
                f"{predicted[i, j]:.4g} (linearised closed loop), beyond its stroke "
                f"+-{sim.stroke[i]:g} (from {sim.initial_outputs[i]:.4g}); reduce "
                f"its amplitude below {design.rms[j] / ratio[i, j]:.4g} or raise the band's lower end")
    return design


def _estimate_frd(rec, design: MultisineDesign, loop_axes: list[str], exc_axes: list[str]):
    """The plant FRD ``P = Y U^-1`` per bin from the period-averaged spectra of each experiment
    (the transient periods skipped), and its standard error from the spread over the periods."""
    N, n_exp, n_seg, P = design.period_samples, len(exc_axes), design.samples_per_experiment, design.periods
    Yp = np.zeros((len(loop_axes), n_exp, P, design.bins.size), dtype=complex)
    Up = np.zeros((n_exp, n_exp, P, design.bins.size), dtype=complex)
    in_rows = [loop_axes.index(a) for a in exc_axes]
    for e in range(n_exp):
        start = e * n_seg + design.transient_periods * N
        seg_y = rec.measured[:, start:start + P * N].reshape(len(loop_axes), P, N)
        seg_u = rec.command[in_rows, start:start + P * N].reshape(n_exp, P, N)
        Yp[:, e] = np.fft.rfft(seg_y, axis=-1)[..., design.bins]
        Up[:, e] = np.fft.rfft(seg_u, axis=-1)[..., design.bins]
    # per bin: Y (n_out, n_exp) = P (n_out, n_in) U (n_in, n_exp)  ->  P = Y U^-1
    est = _ratio(Yp.mean(axis=2), Up.mean(axis=2))
    per_period = np.stack([_ratio(Yp[:, :, p], Up[:, :, p]) for p in range(P)])
    return est, per_period.std(axis=0, ddof=1) / math.sqrt(P)


def _per_axis(value, axes, what) -> np.ndarray:
    """A per-axis value from a mapping, a scalar, or a (translation, rotation) pair."""
    if isinstance(value, Mapping):
        missing = [a for a in axes if a not in value]
        if missing:
            raise ExperimentError(f"{what} has no value for {missing}; give one per excited axis {list(axes)}")
        out = np.array([float(value[a]) for a in axes])
    elif isinstance(value, (tuple, list)) and len(value) == 2:
        out = np.array([float(value[1] if a.startswith("theta") else value[0]) for a in axes])
    else:
        out = np.full(len(axes), float(value))
    if not np.all(np.isfinite(out)) or np.any(out <= 0):
        raise ExperimentError(f"{what} must be > 0 for every axis; got {out.tolist()}")
    return out


def _excitation_records(design: MultisineDesign, rows: list[int], n_axes: int) -> np.ndarray:
    """The additive command records ``(n_axes, n)`` of all experiments back to back.

    In the first transient period of each experiment the new multisine fades in and the previous
    one (continued, it is periodic) fades out with a raised cosine: the compensated excitation is
    large at low frequencies, where the loop cancels it in steady state, and an abrupt switch
    would kick the loop far from its operating point. Without transient periods nothing fades.
    """
    N, n_seg = design.period_samples, design.samples_per_experiment
    n_exp = len(rows)
    out = np.zeros((n_axes, n_seg * n_exp))
    reps = design.transient_periods + design.periods
    # Fade over the first half of the transient span; the second half lets the loop settle
    # (its slowest pole decays in tens of ms, but the compensated excitation is up to ~1e3 times
    # the command at the lowest bins, so the residue of a fade that ends at the first measured
    # period still shows there at the percent level).
    n_fade = design.transient_periods * N // 2
    ramp = 0.5 * (1.0 - np.cos(np.pi * np.arange(n_fade) / max(n_fade, 1)))
    for e, row in enumerate(rows):
        seg = np.tile(design.period_signal(e), reps)
        if n_fade > 0:
            seg[:n_fade] *= ramp
            if e > 0:
                prev = np.tile(design.period_signal(e - 1), -(-n_fade // N))[:n_fade]
                out[rows[e - 1], e * n_seg:e * n_seg + n_fade] += prev * (1.0 - ramp)
        out[row, e * n_seg:(e + 1) * n_seg] += seg
    return out


def _ratio(Y: np.ndarray, U: np.ndarray) -> np.ndarray:
    """``Y U^-1`` per bin: Y (n_out, n_exp, n_bins), U (n_in, n_exp, n_bins) -> (n_out, n_in, n_bins)."""
    Yk = np.moveaxis(Y, -1, 0)              # (n_bins, n_out, n_exp)
    Uk = np.moveaxis(U, -1, 0)              # (n_bins, n_in, n_exp)
    cond = np.linalg.cond(Uk)
    if not np.all(np.isfinite(cond)) or np.any(cond > 1e12):
        raise DataError("the measured input spectra are singular at some bins (an input without excitation?)")
    # P U = Y  <=>  U^T P^T = Y^T
    Pt = np.linalg.solve(np.swapaxes(Uk, 1, 2), np.swapaxes(Yk, 1, 2))
    return np.moveaxis(np.swapaxes(Pt, 1, 2), 0, -1)


def _closed_loop_responses(sim: ClosedLoopSimulator, omega: np.ndarray):
    """``(T_y, T_u)`` of the linearised sampled loop at ``omega``: additive command input r ->
    outputs y and -> command u, each ``(n_axes, n_axes, n_freq)``; None without a linearisation.

    The loop of :func:`casapeak.loop.discrete_closed_loop` (command ``u + r`` through the
    ``d``-sample delay line, ``u = -K y``) by its blocks: with the ZOH-sampled plant ``P(z)`` and the
    discrete controllers ``K(z)`` (block diagonal), ``G = P z^-d``, ``T_y = (I + G K)^-1 G`` and
    ``T_u = (I + K G)^-1``. The same numbers as ``(zI - F)^-1`` of the whole closed loop (to
    rounding: ``tests/test_identify.py``), with solves of the plant's and each axis controller's
    size instead of the whole loop's.
    """
    if getattr(sim, "linearisation", None) is None:
        return None
    A, B, C = sim.linearisation
    fs, d, na = sim.sample_rate_hz, sim.delay_samples, len(sim.axes)
    nx = A.shape[0]
    M = scipy.linalg.expm(np.block([[A, B], [np.zeros((B.shape[1], nx + B.shape[1]))]]) / fs)
    Ap, Bp = M[:nx, :nx], M[:nx, nx:]
    z = np.exp(1j * np.asarray(omega) / fs)
    P = np.moveaxis(C @ np.linalg.solve(z[:, None, None] * np.eye(nx)[None] - Ap[None],
                                        np.broadcast_to(Bp.astype(complex), (z.size, nx, na))), 0, -1)
    K = np.zeros((na, na, z.size), dtype=complex)
    Ac, Bc, Cc, Dc = sim.controller_abcd
    i0 = 0
    for i, n_i in enumerate(sim.controller_states):
        blk = slice(i0, i0 + n_i)
        K[i, i] = Dc[i, i]
        if n_i:
            x = np.linalg.solve(z[:, None, None] * np.eye(n_i)[None] - Ac[blk, blk][None],
                                np.broadcast_to(Bc[blk, i:i + 1].astype(complex), (z.size, n_i, 1)))
            K[i, i] += (Cc[i:i + 1, blk] @ x)[:, 0, 0]
        i0 += n_i
    G = P * z[None, None, :] ** (-d)
    GK = np.einsum("ijf,jkf->fik", G, K)
    KG = np.einsum("ijf,jkf->fik", K, G)
    T_y = np.moveaxis(np.linalg.solve(np.eye(na)[None] + GK, np.moveaxis(G, -1, 0)), 0, -1)
    T_u = np.moveaxis(np.linalg.inv(np.eye(na)[None] + KG), 0, -1)
    return T_y, T_u


def _predict_peaks(sim: ClosedLoopSimulator, design: MultisineDesign, exc_axes, T_y) -> np.ndarray:
    """Peak of each output's periodic response to each input's excitation (linearised loop), ``(n_axes, n_exc)``."""
    peaks = np.zeros((len(sim.axes), len(exc_axes)))
    for j, a in enumerate(exc_axes):
        col = sim.axes.index(a)
        spec = np.zeros((len(sim.axes), design.period_samples // 2 + 1), dtype=complex)
        spec[:, design.bins] = (T_y[:, col, :] * design.amplitudes[j] * np.exp(1j * design.phases_rad[j])
                                * design.period_samples / 2)
        peaks[:, j] = np.max(np.abs(np.fft.irfft(spec, n=design.period_samples, axis=-1)), axis=-1)
    return peaks
