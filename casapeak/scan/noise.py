"""Floor vibration and sensor noise for the closed-loop simulations, from a seeded generator.

Both are drawn before the simulation starts, from independent child streams of one
``numpy.random.SeedSequence(seed)`` (stream 0: floor vibration, stream 1: sensor noise), so the
same seed gives bit-identical records and switching one source off does not change the other.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from casapeak.exceptions import ExperimentError

__all__ = ["FLOOR_INPUTS", "FloorVibration", "SensorNoise", "default_sensor_rms", "noise_streams",
           "disturbance_stream"]

#: Floor-acceleration input names of the shipped stage FMU, in order.
FLOOR_INPUTS = ("floor_acc_x", "floor_acc_y", "floor_acc_z")


# The numpydoc layout of a settings class; its fields are the floor's own.
@dataclass(frozen=True)
class FloorVibration:
    """Band-limited Gaussian floor acceleration, the same level on each floor input.

    Parameters
    ----------
    rms_m_s2 : float
        RMS acceleration of each component, m/s^2. Default 1e-4 m/s^2: the base frame of a
        precision machine on vibration isolators (a bare quiet lab floor, about VC-C class,
        is ~1e-3 m/s^2 at 10-20 Hz).
    band_hz : (float, float)
        Pass band of the 4th-order Butterworth band-pass that shapes white noise, Hz.
    inputs : tuple of str
        FMU input names that receive the acceleration (one independent record each).
    """

    rms_m_s2: float = 1e-4
    band_hz: tuple[float, float] = (1.0, 200.0)
    inputs: tuple[str, ...] = FLOOR_INPUTS

    def __post_init__(self):
        lo, hi = self.band_hz
        if not (math.isfinite(self.rms_m_s2) and self.rms_m_s2 >= 0):
            raise ExperimentError(f"floor vibration rms_m_s2 must be finite and >= 0; got {self.rms_m_s2!r}")
        if not (0 < lo < hi):
            raise ExperimentError(f"floor vibration band_hz must be (low, high) with 0 < low < high; "
                                  f"got {self.band_hz}")

    def generate(self, rng: np.random.Generator, n_samples: int, sample_rate_hz: float) -> np.ndarray:
        """Records of shape ``(len(inputs), n_samples)`` in m/s^2.

        White Gaussian noise through the band-pass, scaled by the filter's noise gain
        (the root of its impulse response energy) so that the expected RMS is ``rms_m_s2``
        whatever the record length.

        Parameters
        ----------
        rng : numpy.random.Generator
            The floor's stream (the first of :func:`noise_streams`).
        n_samples : int
            Samples per record.
        sample_rate_hz : float
            The loop's sample rate, Hz; ``band_hz`` must lie below its Nyquist frequency.
        """
        lo, hi = self.band_hz
        nyquist_hz = sample_rate_hz / 2
        if hi >= nyquist_hz:
            raise ExperimentError(f"floor vibration band {self.band_hz} Hz reaches the Nyquist frequency "
                                  f"{nyquist_hz:g} Hz of the {sample_rate_hz:g} Hz loop; lower band_hz[1]")
        sos = signal.butter(4, [lo, hi], btype="bandpass", fs=sample_rate_hz, output="sos")
        # Noise gain from the impulse response: 20 time constants of the lowest corner is
        # long enough for the energy sum to converge to well below 1e-6 relative.
        n_imp = int(20 * sample_rate_hz / lo)
        impulse = np.zeros(n_imp)
        impulse[0] = 1.0
        gain = math.sqrt(float(np.sum(signal.sosfilt(sos, impulse) ** 2)))
        white = rng.standard_normal((len(self.inputs), n_samples))
        return signal.sosfilt(sos, white, axis=1) * (self.rms_m_s2 / gain)


def default_sensor_rms(axes) -> dict[str, float]:
    """Default sensor noise RMS per axis: 1 nm on translations, 5 nrad on rotations.

    Parameters
    ----------
    axes : iterable of str
        Measured output names; ``theta*`` names are rotations (rad), the others translations (m).
    """
    return {a: (5e-9 if a.startswith("theta") else 1e-9) for a in axes}


@dataclass(frozen=True)
class SensorNoise:
    """White Gaussian measurement noise added to each measured output.

    Parameters
    ----------
    rms : dict axis -> float or None
        RMS per measured output (m or rad). ``None`` uses :func:`default_sensor_rms`.
    """

    rms: Mapping[str, float] | None = field(default=None)

    def levels(self, axes) -> np.ndarray:
        """RMS per axis in ``axes`` order (m or rad), 0 for an axis not given.

        Parameters
        ----------
        axes : sequence of str
            The measured outputs; noise given for another name is an error.
        """
        rms = default_sensor_rms(axes) if self.rms is None else dict(self.rms)
        unknown = sorted(set(rms) - set(axes))
        if unknown:
            raise ExperimentError(f"sensor noise given for {unknown}, which are not measured axes; "
                                  f"the axes are {list(axes)}")
        values = np.array([float(rms.get(a, 0.0)) for a in axes])
        if not np.all(np.isfinite(values)) or np.any(values < 0):
            raise ExperimentError(f"sensor noise rms must be finite and >= 0; got {rms}")
        return values

    def generate(self, rng: np.random.Generator, axes, n_samples: int) -> np.ndarray:
        """Records of shape ``(len(axes), n_samples)`` (m or rad).

        Parameters
        ----------
        rng : numpy.random.Generator
            The sensors' stream (the second of :func:`noise_streams`).
        axes : sequence of str
            The measured outputs, in record order.
        n_samples : int
            Samples per record.
        """
        return rng.standard_normal((len(axes), n_samples)) * self.levels(axes)[:, None]


def noise_streams(seed: int | None) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent generators for (floor vibration, sensor noise) from one seed.

    Parameters
    ----------
    seed : int or None
        Root of the ``numpy.random.SeedSequence`` (None: fresh entropy, not reproducible).
    """
    floor_seq, sensor_seq = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(floor_seq), np.random.default_rng(sensor_seq)


def disturbance_stream(seed: int | None) -> np.random.Generator:
    """The generator of a configured disturbance's phases and noise: the third child of ``seed``
    (the first two are :func:`noise_streams`'s, which it leaves unchanged).

    Parameters
    ----------
    seed : int or None
        The same root seed as :func:`noise_streams` takes.
    """
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])
