"""A configurable disturbance for any plant: lines, position-periodic lines and broadband noise.

Each component acts at a named plant signal, ``"input:NAME"`` (added to that FMU input, in the
input's units) or ``"output:NAME"`` (added to that measured output, in the output's units, so the
loop sees ``e = r - (y + d)``):

- :class:`Line`: ``a sin(2 pi f t + phi)`` and its harmonics ``(a / k) sin(2 pi k f t + phi_k)``,
  ``k = 1 .. harmonics``;
- :class:`PositionLine`: the same in the scanned axis's position ``p``, period ``pitch_m``
  (``a sin(2 pi k p / pitch + phi_k) / k``), like a motor's cogging: at constant velocity ``v`` its
  frequency is ``v / pitch``;
- :class:`BroadbandNoise`: white noise of standard deviation ``rms`` per sample.

Phases are drawn from the seed, so one seed gives one record. A disturbance turns into signals
for the sampled loop with :meth:`Disturbance.signals`; :func:`linear_error_record` puts it
through a linear loop instead (``e = -S (d_y + P d_u)``), for a study without a simulated scan.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from casapeak.exceptions import ExperimentError, SpecificationError

__all__ = ["Line", "PositionLine", "BroadbandNoise", "Disturbance", "parse_disturbance", "linear_error_record"]

_KINDS = ("input", "output")


def _split_at(at: str) -> tuple[str, str]:
    kind, sep, name = str(at).partition(":")
    if not sep or kind not in _KINDS or not name:
        raise SpecificationError(f"'at' must be 'input:NAME' or 'output:NAME'; got {at!r}")
    return kind, name


def _harmonic_phases(rng: np.random.Generator, harmonics: int) -> np.ndarray:
    return rng.uniform(0.0, 2.0 * np.pi, harmonics)


@dataclass(frozen=True)
class Line:
    """A line at a fixed frequency and its harmonics.

    Parameters
    ----------
    at : str
        ``"input:NAME"`` or ``"output:NAME"``.
    freq_hz : float
        Fundamental frequency, Hz.
    amplitude : float
        Amplitude of the fundamental, in the units of the signal it is added to; harmonic ``k``
        has ``amplitude / k``.
    harmonics : int
        Number of lines (1: the fundamental only).
    """

    at: str
    freq_hz: float
    amplitude: float
    harmonics: int = 1

    def frequencies_hz(self) -> np.ndarray:
        return self.freq_hz * np.arange(1, self.harmonics + 1)


# A line in position, not in time: its fields' docs are alike to Line's (and BroadbandNoise's 'at'),
# what it is and does is its own.
@dataclass(frozen=True)
class PositionLine:
    """A line periodic in the scanned axis's position (cogging-like).

    Parameters
    ----------
    at : str
        ``"input:NAME"`` or ``"output:NAME"``.
    pitch_m : float
        Period in position, m (rad for a rotation axis).
    amplitude : float
        Amplitude of the fundamental (harmonic ``k``: ``amplitude / k``).
    harmonics : int
    """

    at: str
    pitch_m: float
    amplitude: float
    harmonics: int = 1

    def frequencies_hz(self, velocity_m_s: float) -> np.ndarray:
        """The lines' frequencies at a constant velocity, ``k |v| / pitch_m``, Hz.

        Parameters
        ----------
        velocity_m_s : float
            Velocity of the scanned axis, m/s (rad/s for a rotation axis); its sign does not matter.
        """
        return abs(velocity_m_s) / self.pitch_m * np.arange(1, self.harmonics + 1)


@dataclass(frozen=True)
class BroadbandNoise:
    """White noise of standard deviation ``rms`` per sample at ``at``.

    Parameters
    ----------
    at : str
        ``"input:NAME"`` or ``"output:NAME"``.
    rms : float
        Standard deviation per sample, in the units of the signal it is added to.
    """

    at: str
    rms: float


@dataclass(frozen=True)
class Disturbance:
    """The disturbance added in the loop: lines, position-periodic lines and broadband noise.

    Parameters
    ----------
    lines : tuple of Line
        Lines at fixed frequencies.
    position_lines : tuple of PositionLine
        Lines periodic in the scanned axis's position.
    noise : tuple of BroadbandNoise
        White noise sources.
    """

    lines: tuple[Line, ...] = ()
    position_lines: tuple[PositionLine, ...] = ()
    noise: tuple[BroadbandNoise, ...] = ()

    @property
    def components(self) -> tuple:
        return (*self.lines, *self.position_lines, *self.noise)

    def __bool__(self) -> bool:
        return bool(self.components)

    def check_names(self, inputs: Sequence[str], outputs: Sequence[str], where: str = "disturbance") -> None:
        """Raise SpecificationError if a component acts at a signal the plant does not have.

        Parameters
        ----------
        inputs, outputs : sequence of str
            The plant's input and output names.
        where : str
            Where the disturbance was given, for the message (``'disturbance'``: the config table).
        """
        problems = []
        pools = {"input": list(inputs), "output": list(outputs)}
        for c in self.components:
            kind, name = _split_at(c.at)
            if name not in pools[kind]:
                problems.append(f"{where}: {c.at!r} names no plant {kind}; its {kind}s are {pools[kind]}")
        if problems:
            raise SpecificationError("; ".join(problems))

    def expected_frequencies_hz(self, velocity_m_s: float | None = None) -> list[float]:
        """Frequencies of every line (position lines at ``velocity_m_s``), Hz, sorted.

        Parameters
        ----------
        velocity_m_s : float, optional
            Scan velocity, m/s; without it the position lines are left out.
        """
        f = [float(x) for line in self.lines for x in line.frequencies_hz()]
        if velocity_m_s is not None:
            f += [float(x) for line in self.position_lines for x in line.frequencies_hz(velocity_m_s)]
        return sorted(f)

    def signals(self, t_s: np.ndarray, position: np.ndarray | None, rng: np.random.Generator
                ) -> dict[tuple[str, str], np.ndarray]:
        """Time signals per ``(kind, name)`` on the time base ``t_s`` (s).

        Parameters
        ----------
        t_s : ndarray, shape (n_t,)
            Sample times, s.
        position : ndarray, shape (n_t,), or None
            The scanned axis's position at ``t_s``, m (needed by position lines only).
        rng : numpy.random.Generator
            Draws the lines' phases and the noise (one seed, one record).
        """
        t = np.asarray(t_s, dtype=float)
        out: dict[tuple[str, str], np.ndarray] = {}

        def add(at, signal):
            key = _split_at(at)
            out[key] = out.get(key, 0.0) + signal

        for line in self.lines:
            phases = _harmonic_phases(rng, line.harmonics)
            add(line.at, sum(line.amplitude / k * np.sin(2 * np.pi * k * line.freq_hz * t + phases[k - 1])
                             for k in range(1, line.harmonics + 1)))
        for line in self.position_lines:
            if position is None:
                raise ExperimentError("a position-periodic disturbance line needs the scanned axis's position")
            p = np.asarray(position, dtype=float)
            phases = _harmonic_phases(rng, line.harmonics)
            add(line.at, sum(line.amplitude / k * np.sin(2 * np.pi * k * p / line.pitch_m + phases[k - 1])
                             for k in range(1, line.harmonics + 1)))
        for n in self.noise:
            add(n.at, n.rms * rng.standard_normal(t.size))
        return {k: np.broadcast_to(v, t.shape).astype(float) for k, v in out.items()}

    def to_dict(self) -> dict:
        return {"lines": [asdict(x) for x in self.lines],
                "position_lines": [asdict(x) for x in self.position_lines],
                "noise": [asdict(x) for x in self.noise]}


_FIELDS = {
    "lines": (Line, {"at": str, "freq_hz": float, "amplitude": float, "harmonics": int}),
    "position_lines": (PositionLine, {"at": str, "pitch_m": float, "amplitude": float, "harmonics": int}),
    "noise": (BroadbandNoise, {"at": str, "rms": float}),
}
_OPTIONAL = {"harmonics"}
_POSITIVE = {"freq_hz", "pitch_m", "amplitude", "rms"}


def parse_disturbance(table: Mapping, where: str = "disturbance", problems: list[str] | None = None
                      ) -> Disturbance | None:
    """A :class:`Disturbance` from the config's ``[disturbance]`` table.

    Every problem is appended to ``problems`` with its location (``disturbance.lines[0].freq_hz``);
    without a list, a SpecificationError lists them all. Returns None when there were problems.

    Parameters
    ----------
    table : mapping
        ``lines``, ``position_lines`` and ``noise``: arrays of tables with the fields of
        :class:`Line`, :class:`PositionLine` and :class:`BroadbandNoise`.
    where : str
        The table's location in the config, the prefix of each problem.
    problems : list of str, optional
        Where the problems go (the config check passes its own list).
    """
    own = problems is None
    problems = [] if own else problems
    n_before = len(problems)
    parts = {}
    for key, (cls, fields) in _FIELDS.items():
        entries = table.get(key, [])
        items = []
        for i, entry in enumerate(entries):
            loc = f"{where}.{key}[{i}]"
            if not isinstance(entry, Mapping):
                problems.append(f"{loc}: expected a table {{{', '.join(fields)}}}, got {entry!r}")
                continue
            unknown = sorted(set(entry) - set(fields))
            if unknown:
                problems.append(f"{loc}: unknown key(s) {unknown}; keys are {list(fields)}")
            values = {}
            for name, kind in fields.items():
                if name not in entry:
                    if name not in _OPTIONAL:
                        problems.append(f"{loc}.{name}: missing")
                    continue
                v = entry[name]
                if kind is str:
                    if not isinstance(v, str):
                        problems.append(f"{loc}.{name}: expected a string, got {v!r}")
                        continue
                    try:
                        _split_at(v)
                    except SpecificationError as err:
                        problems.append(f"{loc}.{name}: {err}")
                        continue
                elif kind is int:
                    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 20:
                        problems.append(f"{loc}.{name}: expected an integer 1..20, got {v!r}")
                        continue
                else:
                    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                        problems.append(f"{loc}.{name}: expected a finite number, got {v!r}")
                        continue
                    v = float(v)
                    if name in _POSITIVE and not v > 0:
                        problems.append(f"{loc}.{name}: expected > 0, got {v!r}")
                        continue
                values[name] = v
            if len(values) == len(fields) or (set(fields) - set(values)) <= _OPTIONAL:
                items.append(cls(**values))
        parts[key] = tuple(items)
    if len(problems) > n_before:
        if own:
            raise SpecificationError(f"{where}: " + "; ".join(problems))
        return None
    return Disturbance(**parts)


def linear_error_record(disturbance: Disturbance, P_at, C_at, inputs: Sequence[str], outputs: Sequence[str],
                        t_s: np.ndarray, position: np.ndarray | None, velocity_m_s: float | None,
                        rng: np.random.Generator, noise_std: Mapping[str, float] | None = None) -> np.ndarray:
    """The error ``e = -S (d_y + P d_u)`` of a linear loop for ``disturbance``, ``(n_out, n_t)``.

    Lines and position lines (at ``velocity_m_s``) are put through the loop exactly, one phasor
    per line, ``S = (I + P C)^-1`` at its frequency; broadband noise (and ``noise_std`` per output,
    sensor noise) through ``S`` on the FFT bins of the record (circular, the record's length).

    Parameters
    ----------
    disturbance : Disturbance
        What acts on the loop.
    P_at, C_at : callable(omega) -> (n, n, n_w) complex
        Plant (with its loop delay) and controller responses at ``omega`` (rad/s), inputs and
        outputs in the order of ``inputs`` / ``outputs``.
    inputs, outputs : sequence of str
        The plant's input and output names, in the order of the responses' columns and rows.
    t_s : ndarray, shape (n_t,)
        Uniform sample times of the record, s.
    position : ndarray, shape (n_t,), or None
        The scanned axis's position at ``t_s``, m (position lines act through it).
    velocity_m_s : float or None
        Scan velocity, m/s, that sets the position lines' frequencies.
    rng : numpy.random.Generator
        Draws the phases and the noise.
    noise_std : mapping of str to float, optional
        Sensor-noise standard deviation per output name, in the output's units.
    """
    t = np.asarray(t_s, dtype=float)
    n = len(outputs)
    col = {name: j for j, name in enumerate(inputs)}
    row = {name: i for i, name in enumerate(outputs)}
    e = np.zeros((n, t.size))

    def through_loop(kind, name, freq_hz, amp, phase):
        w = np.array([2 * np.pi * freq_hz])
        P = P_at(w)[:, :, 0]
        C = C_at(w)[:, :, 0]
        S = np.linalg.inv(np.eye(n) + P @ C)
        d = np.zeros(n, dtype=complex)
        if kind == "output":
            d[row[name]] = 1.0
            resp = -S @ d
        else:
            d[col[name]] = 1.0
            resp = -S @ (P @ d)
        for i in range(n):
            e[i] += amp * np.abs(resp[i]) * np.sin(2 * np.pi * freq_hz * t + phase + np.angle(resp[i]))

    for line in disturbance.lines:
        kind, name = _split_at(line.at)
        phases = _harmonic_phases(rng, line.harmonics)
        for k in range(1, line.harmonics + 1):
            through_loop(kind, name, k * line.freq_hz, line.amplitude / k, phases[k - 1])
    for line in disturbance.position_lines:
        if velocity_m_s is None:
            raise ExperimentError("a position-periodic disturbance line needs the scan velocity")
        kind, name = _split_at(line.at)
        phases = _harmonic_phases(rng, line.harmonics)
        for k in range(1, line.harmonics + 1):
            through_loop(kind, name, k * abs(velocity_m_s) / line.pitch_m, line.amplitude / k, phases[k - 1])
    broadband = list(disturbance.noise) + [BroadbandNoise(f"output:{a}", float(s))
                                           for a, s in (noise_std or {}).items() if s > 0]
    if broadband:
        d_u = np.zeros((len(inputs), t.size))
        d_y = np.zeros((n, t.size))
        for c in broadband:
            kind, name = _split_at(c.at)
            target = d_y[row[name]] if kind == "output" else d_u[col[name]]
            target += c.rms * rng.standard_normal(t.size)
        fs = 1.0 / (t[1] - t[0])
        f = np.fft.rfftfreq(t.size, 1.0 / fs)
        w = 2 * np.pi * np.maximum(f, f[1] * 1e-3)  # the DC bin at a tiny frequency (P may have integrators)
        P, C = P_at(w), C_at(w)
        Dy, Du = np.fft.rfft(d_y, axis=1), np.fft.rfft(d_u, axis=1)
        E = np.zeros_like(Dy)
        for k in range(f.size):
            S = np.linalg.solve(np.eye(n) + P[:, :, k] @ C[:, :, k], np.eye(n))
            E[:, k] = -S @ (Dy[:, k] + P[:, :, k] @ Du[:, k])
        e += np.fft.irfft(E, n=t.size, axis=1)
    return e
