"""Open-loop multisine identification of a plant FRD, for an FMU that cannot be linearised.

A Co-Simulation-only FMU exposes no equations to linearise and no state vector, and the closed-loop
identification of :mod:`casapeak.scan.identify` needs controllers, which need a plant FRD to be
tuned from. This experiment needs neither: each input in turn gets a periodic multisine (period
``1 / resolution_hz``, every bin of ``band_hz``) through the same sampled loop as the scan (zero-order
hold, ``delay_samples`` of computation delay) with the controllers switched off, and

    P_ij(w_k) = Y_i(w_k) / U_j(w_k)

on the bins, from the average over the measured periods. The response of a plant with free
rigid-body modes (a free mass) to a zero-mean periodic force is periodic plus a linear drift
``a + b t`` (its initial velocity); the drift is removed exactly before averaging, from
``y(t + T) - y(t) = b T``. Lightly damped modes need the discarded ``transient_periods`` to decay.

The excitation's amplitude spectrum rises as ``(f / knee_hz)^2`` above ``knee_hz`` (flat below),
so that a mass line's output stays level across the band; its RMS is ``rms`` in the input's units.
The FRD includes the hold and the delay, like the linearised FRD with ``LOOP_DELAY_S``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from casapeak.exceptions import ExperimentError
from casapeak.frd import FRD

__all__ = ["OpenLoopIdentification", "identify_open_loop", "multisine_period"]

log = logging.getLogger(__name__)


# The numpydoc layout of a result class; its fields are this module's own.
@dataclass
class OpenLoopIdentification:
    """The identified FRD on the excited bins and how it was measured.

    Attributes
    ----------
    frd : FRD
        ``(n_outputs, n_inputs, n_bins)``, omega on the bins (rad/s).
    noise_std : (n_outputs, n_inputs, n_bins)
        Standard deviation of ``P_ij`` over the periods, divided by sqrt(periods) (the estimate's).
    metadata : dict
    """

    frd: FRD
    noise_std: np.ndarray
    metadata: dict = field(default_factory=dict)


def multisine_period(n_samples: int, bins: np.ndarray, freq_hz: np.ndarray, rms: float, knee_hz: float,
                     rng: np.random.Generator) -> np.ndarray:
    """One period of ``sum_k a_k cos(2 pi k n / N + phi_k)`` with ``a_k ~ max(f_k, knee)^2``, RMS ``rms``.

    Parameters
    ----------
    n_samples : int
        ``N``, samples per period.
    bins : ndarray of int
        The excited bins ``k`` (``0 < k <= N / 2``).
    freq_hz : ndarray
        Their frequencies, Hz (``k`` times the sample rate over ``N``).
    rms : float
        RMS of the period, in the input's units.
    knee_hz : float
        Frequency above which the amplitude rises as ``(f / knee_hz)^2``, Hz (flat below).
    rng : numpy.random.Generator
        Draws the phases ``phi_k``, uniform in ``[0, 2 pi)``.

    Returns
    -------
    ndarray
        The ``N`` samples of one period.
    """
    a = (np.maximum(freq_hz, knee_hz) / knee_hz) ** 2
    phases = rng.uniform(0, 2 * np.pi, bins.size)
    spectrum = np.zeros(n_samples // 2 + 1, dtype=complex)
    spectrum[bins] = a * np.exp(1j * phases)
    u = np.fft.irfft(spectrum, n=n_samples)
    return u * (rms / np.sqrt(np.mean(u ** 2)))


def identify_open_loop(fmu_path, inputs: Sequence[str], outputs: Sequence[str], *, band_hz=(1.0, 500.0),
                       resolution_hz: float = 1.0, periods: int = 3, transient_periods: int = 1,
                       rms: float = 1.0, knee_hz: float = 10.0, seed: int | None = 0,
                       sample_rate_hz: float = 10_000.0, delay_samples: int = 1,
                       parameters: Mapping[str, float] | None = None, stroke: Mapping[str, float] | None = None,
                       sensor_noise=True, kind: str = "auto", progress: bool = False) -> OpenLoopIdentification:
    """Identify the ``outputs x inputs`` FRD of an FMU open loop (see the module docstring).

    Parameters
    ----------
    fmu_path : path
        Model Exchange or Co-Simulation FMU.
    inputs, outputs : sequence of str
        Inputs excited one experiment each (columns) and outputs measured (rows).
    band_hz, resolution_hz : (float, float), float
        Excited band and bin spacing (period ``1 / resolution_hz``), Hz.
    periods, transient_periods : int
        Periods averaged and periods discarded first.
    rms : float
        RMS of the excitation, input units.
    knee_hz : float
        The excitation's amplitude rises as ``(f / knee_hz)^2`` above it (flat below), Hz.
    seed : int or None
        Phases and sensor noise.
    sample_rate_hz, delay_samples : float, int
        The sampled loop's rate and computation delay (as the scan's).
    parameters, stroke, sensor_noise, kind :
        As in :class:`casapeak.scan.ClosedLoopSimulator` / :func:`casapeak.scan.run_scan`.
    progress : bool, optional
        Show a progress bar per experiment.

    Raises
    ------
    ExperimentError
        A band with fewer than 2 bins, fewer than 2 periods, ``rms``, ``resolution_hz`` or
        ``knee_hz`` not > 0, not one input per output, an axis leaving its stroke (an unstable or
        drifting plant driven too hard: lower ``rms`` or raise ``band_hz[0]``).
    """
    from casapeak.scan.noise import SensorNoise, noise_streams
    from casapeak.scan.simulate import ClosedLoopSimulator

    inputs, outputs = list(inputs), list(outputs)
    fs = float(sample_rate_hz)
    if not (periods >= 2 and transient_periods >= 0):
        raise ExperimentError(f"periods must be >= 2 and transient_periods >= 0; got {periods}, {transient_periods}")
    if not (rms > 0 and resolution_hz > 0 and knee_hz > 0):
        raise ExperimentError(f"rms, resolution_hz and knee_hz must be > 0; got {rms}, {resolution_hz}, {knee_hz}")
    N = int(round(fs / resolution_hz))
    k_lo = int(np.ceil(band_hz[0] / resolution_hz - 1e-9))
    k_hi = int(np.floor(min(band_hz[1], 0.45 * fs) / resolution_hz + 1e-9))
    bins = np.arange(max(k_lo, 1), k_hi + 1)
    if bins.size < 2:
        raise ExperimentError(f"band {band_hz} Hz at {resolution_hz:g} Hz resolution has fewer than 2 bins")
    freq = bins * fs / N
    rng_phase = np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[3])
    n_total = (transient_periods + periods) * N
    if len(inputs) != len(outputs) or not inputs:
        raise ExperimentError(f"open-loop identification pairs one input per output (the scan's loop with the "
                              f"controllers off); got inputs {inputs}, outputs {outputs}")
    zero = {a: (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.zeros((1, 1))) for a in outputs}
    response = np.zeros((len(outputs), len(inputs), bins.size), dtype=complex)
    spread = np.zeros_like(response, dtype=float)
    t0 = time.perf_counter()
    interface = None
    for j, name in enumerate(inputs):
        u = multisine_period(N, bins, freq, rms, knee_hz, rng_phase)
        sim = ClosedLoopSimulator(fmu_path, zero, axes=outputs, actuators=dict(zip(outputs, inputs)),
                                  sample_rate_hz=fs, delay_samples=delay_samples, parameters=parameters,
                                  kind=kind, stroke=stroke)
        try:
            interface = sim.plant.kind
            ff = np.zeros((len(outputs), n_total))
            ff[j] = np.tile(u, transient_periods + periods)
            _, rng_sensor = noise_streams(None if seed is None else seed + j)
            sn = SensorNoise() if sensor_noise is True else (sensor_noise or None)
            noise = sn.generate(rng_sensor, sim.axes, n_total) if sn else None
            rec = sim.run(n_total, reference=np.repeat(sim.initial_outputs[:, None], n_total, axis=1),
                          feedforward=ff, sensor_noise=noise, progress=progress,
                          description=f"open-loop multisine on {name}")
        finally:
            sim.close()
        y = rec.measured[:, transient_periods * N:]
        drift = np.mean(y[:, N:] - y[:, :-N], axis=1) / N          # b per sample, exact for periodic + linear
        y = y - drift[:, None] * np.arange(y.shape[1])[None, :]
        per_period = y.reshape(len(outputs), periods, N)
        Y = np.fft.rfft(per_period, axis=2)[:, :, bins]            # (n_out, periods, n_bins)
        U = np.fft.rfft(u)[bins]
        H = Y / U[None, None, :]
        response[:, j, :] = H.mean(axis=1)
        spread[:, j, :] = np.abs(H - H.mean(axis=1, keepdims=True)).std(axis=1) / np.sqrt(periods)
    frd = FRD(2 * np.pi * freq, response, inputs, outputs,
              {"source": "open-loop multisine", "sample_rate_hz": fs, "delay_samples": delay_samples})
    meta = {"kind": "open-loop multisine", "interface": interface, "band_hz": [float(freq[0]), float(freq[-1])],
            "resolution_hz": float(fs / N), "periods": periods, "transient_periods": transient_periods,
            "rms": rms, "knee_hz": knee_hz, "seed": seed, "sample_rate_hz": fs, "delay_samples": delay_samples,
            "wall_s": time.perf_counter() - t0}
    log.info("open-loop identification of %s: %d inputs, %d bins, %.1f s", fmu_path, len(inputs), bins.size,
             meta["wall_s"])
    return OpenLoopIdentification(frd, spread, meta)
