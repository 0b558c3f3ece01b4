"""Per-axis controllers (a chain of blocks, at most one disturbance observer) and the set of them.

Signal order in an :class:`AxisController` is the order of ``blocks``: the error ``e`` enters the
first block, the last block gives the force/torque command ``u``. Blocks before the disturbance
observer form ``C_pre``, blocks after it ``C_post``; the axis acts on the error as
``C = C_post (C_pre + Q m s^2)/(1 - Q)`` (see :class:`~casapeak.controllers.blocks.DisturbanceObserver`),
or as the plain product of the blocks without an observer. Peak filters are appended at the end
(:meth:`AxisController.with_filters`), so the loop is ``L_i = P_ii C_i F_i`` (paper Sec. 2.2).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from operator import attrgetter

import numpy as np

from casapeak.controllers import statespace
from casapeak.controllers.blocks import (
    MIN_SAMPLES_PER_PERIOD,
    Block,
    DisturbanceObserver,
    PeakFilter,
    block_from_description,
)
from casapeak.exceptions import SpecificationError

__all__ = ["DiscreteStateSpace", "AxisController", "DiscreteControllerSet", "ControllerSet"]


@dataclass(frozen=True)
class DiscreteStateSpace:
    """A discrete-time realisation ``x[k+1] = A x[k] + B e[k]``, ``u[k] = C x[k] + D e[k]``.

    Attributes
    ----------
    A, B, C, D : ndarray
        Shapes (n, n), (n, m), (p, n), (p, m).
    sample_rate_hz : float
        The rate the realisation runs at, Hz (one step ``k`` is ``1 / sample_rate_hz`` s).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    sample_rate_hz: float

    @property
    def abcd(self) -> statespace.StateSpace:
        return self.A, self.B, self.C, self.D

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def frequency_response(self, omega) -> np.ndarray:
        """Response at ``z = exp(j omega / fs)``, complex ``(p, m, n_freq)``.

        Parameters
        ----------
        omega : array_like, shape (n_freq,)
            Frequencies, rad/s (below the Nyquist frequency ``pi fs`` to be meaningful).
        """
        return statespace.discrete_response(self.abcd, omega, self.sample_rate_hz)


class AxisController:
    """The fixed controller of one axis: a chain of blocks (series product, DOB handled as feedback).

    Parameters
    ----------
    name : str
        Axis name (``'x'``, ``'theta_z'``, ...).
    blocks : sequence of Block
        In signal order, error first. At most one :class:`DisturbanceObserver`.
    """

    def __init__(self, name: str, blocks: Sequence[Block]):
        if not isinstance(name, str) or not name:
            raise SpecificationError(f"AxisController: name must be a non-empty string; got {name!r}")
        blocks = list(blocks)
        if not blocks:
            raise SpecificationError(f"AxisController {name!r}: needs at least one block (e.g. a PID)")
        for b in blocks:
            if not isinstance(b, Block):
                raise SpecificationError(f"AxisController {name!r}: blocks must be casapeak.controllers blocks; "
                                         f"got {type(b).__name__}")
        dobs = [i for i, b in enumerate(blocks) if isinstance(b, DisturbanceObserver)]
        if len(dobs) > 1:
            raise SpecificationError(f"AxisController {name!r}: at most one DisturbanceObserver per axis; got {len(dobs)}")
        self.name = name
        self.blocks = tuple(blocks)
        self._dob_index = dobs[0] if dobs else None

    def __repr__(self) -> str:
        return f"AxisController({self.name!r}, blocks=[{', '.join(repr(b) for b in self.blocks)}])"

    def describe(self) -> dict:
        """``{"name": ..., "blocks": [block.describe(), ...]}`` (JSON-serialisable)."""
        return {"name": self.name, "blocks": [b.describe() for b in self.blocks]}

    @classmethod
    def from_description(cls, description: dict) -> AxisController:
        """Inverse of :meth:`describe`."""
        return cls(description["name"], [block_from_description(b) for b in description["blocks"]])

    # --- structure ------------------------------------------------------------------------
    @property
    def disturbance_observer(self) -> DisturbanceObserver | None:
        return None if self._dob_index is None else self.blocks[self._dob_index]

    def _split(self):
        if self._dob_index is None:
            return list(self.blocks), None, []
        i = self._dob_index
        return list(self.blocks[:i]), self.blocks[i], list(self.blocks[i + 1:])

    def with_filters(self, filters: Sequence[PeakFilter] | None) -> AxisController:
        """A copy with peak filters appended in series at the output (``C_i F_i``).

        Parameters
        ----------
        filters : sequence of PeakFilter or None
            The axis's peak filters (None or empty: this controller itself).
        """
        if not filters:
            return self
        for f in filters:
            if not isinstance(f, PeakFilter):
                raise SpecificationError(f"axis {self.name!r}: filters must be PeakFilter; got {type(f).__name__}")
        return AxisController(self.name, [*self.blocks, *filters])

    def characteristic_frequencies_hz(self) -> tuple[float, ...]:
        return tuple(f for b in self.blocks for f in b.characteristic_frequencies_hz())

    # --- the block interface --------------------------------------------------------------
    def frequency_response(self, omega) -> np.ndarray:
        """``C(j omega)``, complex ``(n_freq,)``.

        Parameters
        ----------
        omega : array_like, shape (n_freq,)
            Frequencies, rad/s.
        """
        omega = np.asarray(omega, dtype=float)
        return self._chained(omega.shape, lambda b: b.frequency_response(omega),
                             lambda dob, h: dob.equivalent_response(omega, h))

    def response_at(self, s) -> np.ndarray:
        """``C(s)`` at complex ``s`` (1/s), anywhere in the plane (:meth:`Block.response_at`).

        Parameters
        ----------
        s : array_like of complex, shape (n,)
        """
        s = np.asarray(s, dtype=complex)
        return self._chained(s.shape, lambda b: b.response_at(s), lambda dob, h: dob.equivalent_response_at(s, h))

    def _chained(self, shape, block_response, observer_response) -> np.ndarray:
        """The chain's product of ``block_response(b)``, the DOB (if any) applied to the product of
        the blocks before it by ``observer_response(dob, h)``."""
        pre, dob, post = self._split()
        h = np.ones(shape, dtype=complex)
        for b in pre:
            h = h * block_response(b)
        if dob is not None:
            h = observer_response(dob, h)
            for b in post:
                h = h * block_response(b)
        return h

    def coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """``(num, den)`` of the whole axis controller (exact polynomial products)."""
        pre, dob, post = self._split()
        num, den = np.array([1.0]), np.array([1.0])
        for b in pre:
            n, d = b.coefficients()
            num, den = np.polymul(num, n), np.polymul(den, d)
        if dob is not None:
            num, den = dob.equivalent_coefficients(num, den)
            for b in post:
                n, d = b.coefficients()
                num, den = np.polymul(num, n), np.polymul(den, d)
        return num, den

    def to_transfer_function(self):
        import control

        return control.tf(*self.coefficients())

    @staticmethod
    def _chain(systems: list[statespace.StateSpace]) -> statespace.StateSpace:
        sys = statespace.static_gain(1.0)
        for s in systems:
            sys = statespace.series(sys, s)
        return sys

    def _compose(self, pre_sys, dob_sys, post_sys) -> statespace.StateSpace:
        """Interconnect ``e -> C_pre -> DOB(u_c, e) -> C_post`` (same algebra in continuous and discrete time)."""
        pre = self._chain(pre_sys)
        if dob_sys is None:
            return pre
        A1, B1, C1, D1 = pre
        A2, B2, C2, D2 = dob_sys
        B2c, B2e = B2[:, :1], B2[:, 1:]
        D2c, D2e = D2[:, :1], D2[:, 1:]
        n1, n2 = A1.shape[0], A2.shape[0]
        A = np.block([[A1, np.zeros((n1, n2))], [B2c @ C1, A2]])
        B = np.vstack([B1, B2c @ D1 + B2e])
        C = np.hstack([D2c @ C1, C2])
        D = D2c @ D1 + D2e
        return statespace.series((A, B, C, D), self._chain(post_sys))

    def state_space(self) -> statespace.StateSpace:
        """Continuous realisation ``(A, B, C, D)`` of the axis controller (series of minimal blocks)."""
        pre, dob, post = self._split()
        if dob is None:
            return self._chain([b.state_space() for b in pre])
        return self._compose([b.state_space() for b in pre], dob.two_input_state_space(),
                             [b.state_space() for b in post])

    def check_sample_rate(self, sample_rate_hz: float, min_samples_per_period: float = MIN_SAMPLES_PER_PERIOD) -> float:
        """Raise if one of the axis's blocks cannot run at ``sample_rate_hz``; return the rate as float.

        Parameters
        ----------
        sample_rate_hz : float
            The loop's sample rate, Hz.
        min_samples_per_period : float
            Samples the rate must give per period of each block's highest characteristic frequency.
        """
        fs = float(sample_rate_hz)
        for b in self.blocks:
            try:
                fs = b.check_sample_rate(sample_rate_hz, min_samples_per_period)
            except (SpecificationError, ValueError) as err:
                raise type(err)(f"axis {self.name!r}: {err}") from None
        return fs

    def discretise(self, sample_rate_hz: float, min_samples_per_period: float = MIN_SAMPLES_PER_PERIOD
                   ) -> statespace.StateSpace:
        """Tustin ``(Ad, Bd, Cd, Dd)``: every block discretised with its own prewarp, then interconnected.

        The bilinear map is an algebra homomorphism of transfer functions, so the discrete chain
        equals the Tustin image of the continuous chain block by block (each block exact at its
        own prewarp frequency).

        Parameters
        ----------
        sample_rate_hz : float
            Sample rate of the discrete controller, Hz.
        min_samples_per_period : float
            As :meth:`check_sample_rate`, which runs first.
        """
        fs = self.check_sample_rate(sample_rate_hz, min_samples_per_period)
        pre, dob, post = self._split()
        pre_d = [statespace.tustin(b.state_space(), fs, b.prewarp_rad_s) for b in pre]
        if dob is None:
            return self._chain(pre_d)
        dob_d = statespace.tustin(dob.two_input_state_space(), fs, dob.prewarp_rad_s)
        post_d = [statespace.tustin(b.state_space(), fs, b.prewarp_rad_s) for b in post]
        return self._compose(pre_d, dob_d, post_d)


@dataclass(frozen=True)
class DiscreteControllerSet:
    """The discretised controllers: per axis and as one block-diagonal system (axes in ``axis_order``).

    Attributes
    ----------
    axes : dict of str to DiscreteStateSpace
        Each axis's discrete controller.
    axis_order : tuple of str
        The axes in the order of the block-diagonal system's inputs and outputs.
    sample_rate_hz : float
        Sample rate of all of them, Hz.
    block_diagonal : DiscreteStateSpace
        The axes' controllers as one system (inputs errors, outputs commands).
    """

    axes: dict
    axis_order: tuple
    sample_rate_hz: float
    block_diagonal: DiscreteStateSpace = field(repr=False)

    # The state-space matrices of the block-diagonal system, read through.
    A = property(attrgetter("block_diagonal.A"), doc="State matrix of the block-diagonal system.")
    B = property(attrgetter("block_diagonal.B"), doc="Input matrix of the block-diagonal system.")
    C = property(attrgetter("block_diagonal.C"), doc="Output matrix of the block-diagonal system.")
    D = property(attrgetter("block_diagonal.D"), doc="Feedthrough matrix of the block-diagonal system.")


class ControllerSet:
    """Decentralised controllers, one :class:`AxisController` per axis (diagonal ``C``).

    Parameters
    ----------
    controllers : mapping axis name -> AxisController
    axis_order : sequence of str, optional
        Order of the axes (rows/columns of the diagonal); default: the mapping's order. Must name
        exactly the mapping's axes.
    """

    def __init__(self, controllers: Mapping[str, AxisController], axis_order: Sequence[str] | None = None):
        controllers = dict(controllers)
        order = tuple(controllers) if axis_order is None else tuple(axis_order)
        missing = [a for a in order if a not in controllers]
        extra = [a for a in controllers if a not in order]
        if missing or extra or len(set(order)) != len(order):
            raise SpecificationError(
                f"ControllerSet: axis_order {list(order)} must name each controller exactly once; "
                f"controllers are for {list(controllers)}" + (f"; missing {missing}" if missing else "")
                + (f"; not in axis_order {extra}" if extra else ""))
        for a, c in controllers.items():
            if not isinstance(c, AxisController):
                raise SpecificationError(f"ControllerSet: controller for axis {a!r} must be an AxisController; "
                                         f"got {type(c).__name__}")
        self.controllers = controllers
        self.axis_order = order

    def __repr__(self) -> str:
        return f"ControllerSet(axes={list(self.axis_order)})"

    def __getitem__(self, axis: str) -> AxisController:
        try:
            return self.controllers[axis]
        except KeyError:
            raise SpecificationError(f"ControllerSet: no axis {axis!r}; axes are {list(self.axis_order)}") from None

    def __len__(self) -> int:
        return len(self.axis_order)

    def describe(self) -> dict:
        """``{"axis_order": [...], "axes": {axis: AxisController.describe()}}`` (JSON-serialisable)."""
        return {"axis_order": list(self.axis_order),
                "axes": {a: self.controllers[a].describe() for a in self.axis_order}}

    @classmethod
    def from_description(cls, description: dict) -> ControllerSet:
        """Inverse of :meth:`describe`."""
        axes = description["axes"]
        return cls({a: AxisController.from_description(axes[a]) for a in description["axis_order"]},
                   description["axis_order"])

    def _check_filter_axes(self, filters) -> dict:
        filters = {} if filters is None else dict(filters)
        bad = [a for a in filters if a not in self.controllers]
        if bad:
            raise SpecificationError(f"filters given for unknown axes {bad}; axes are {list(self.axis_order)}")
        return filters

    def with_filters(self, filters: Mapping[str, Sequence[PeakFilter]] | None) -> ControllerSet:
        """A copy with ``filters[axis]`` appended to each axis (``C F``).

        Parameters
        ----------
        filters : mapping of str to sequence of PeakFilter, or None
            Peak filters by axis name; axes left out keep their controller as it is.
        """
        filters = self._check_filter_axes(filters)
        return ControllerSet({a: c.with_filters(filters.get(a)) for a, c in self.controllers.items()}, self.axis_order)

    def frequency_responses(self, omega) -> np.ndarray:
        """Diagonal responses, complex ``(n_axes, n_freq)``, axes in ``axis_order``.

        Parameters
        ----------
        omega : array_like, shape (n_freq,)
            Frequencies, rad/s.
        """
        return np.array([self.controllers[a].frequency_response(omega) for a in self.axis_order])

    def frd(self, omega, inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None):
        """The diagonal controller FRD ``C(j omega)`` (``casapeak.frd.FRD``, n_axes x n_axes).

        Parameters
        ----------
        omega : array_like, shape (n_freq,)
            Frequencies, rad/s, strictly increasing.
        inputs, outputs : sequence of str, optional
            Channel names, one per axis (default: inputs ``e_<axis>``, outputs ``u_<axis>``).
        """
        from casapeak.frd import FRD

        ins = tuple(inputs) if inputs is not None else tuple(f"e_{a}" for a in self.axis_order)
        outs = tuple(outputs) if outputs is not None else tuple(f"u_{a}" for a in self.axis_order)
        return FRD.diagonal(omega, self.frequency_responses(omega), inputs=ins, outputs=outs,
                            metadata={"kind": "controllers", **self.describe()})

    def state_space(self) -> statespace.StateSpace:
        """Block-diagonal continuous realisation (inputs errors, outputs commands, in ``axis_order``)."""
        return statespace.block_diag([self.controllers[a].state_space() for a in self.axis_order])

    def discretise(self, sample_rate_hz: float, min_samples_per_period: float = MIN_SAMPLES_PER_PERIOD
                   ) -> DiscreteControllerSet:
        """Tustin-discretised controllers per axis and block diagonal (see :meth:`AxisController.discretise`).

        Parameters
        ----------
        sample_rate_hz : float
            The loop's sample rate, Hz; every axis is checked against it first.
        min_samples_per_period : float
            Least samples per period of any block's highest characteristic frequency.
        """
        per_axis = {}
        for a in self.axis_order:
            Ad, Bd, Cd, Dd = self.controllers[a].discretise(sample_rate_hz, min_samples_per_period)
            per_axis[a] = DiscreteStateSpace(Ad, Bd, Cd, Dd, float(sample_rate_hz))
        bd = statespace.block_diag([per_axis[a].abcd for a in self.axis_order])
        return DiscreteControllerSet(per_axis, self.axis_order, float(sample_rate_hz),
                                     DiscreteStateSpace(*bd, float(sample_rate_hz)))


