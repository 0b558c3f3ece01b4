"""The closed-loop sample step as one CasADi Function over the FMU's binary (the fast engine).

:class:`casapeak.scan.simulate.ClosedLoopSimulator` runs the same sample loop two ways:

- ``'ctypes'`` (the baseline): a Python loop over the FMU's C functions, eight to ten ctypes
  crossings and four numpy products per sample;
- ``'casadi'`` (this module): CasADi's own FMU import (``casadi.DaeBuilder`` on the unpacked
  archive) gives Functions that call the same binary; one sample (measure, discrete
  controllers, delay line, zero-order hold, ``substeps`` classical RK4 steps) is one CasADi
  Function, and ``mapaccum`` runs it over a chunk of samples with no Python in between.

The sample is the one of the module docstring of :mod:`casapeak.scan.simulate`, in the same
order: ``y_k = g(t_k, x_k, u_{k-1})`` with the inputs held from the previous sample (the
baseline reads the outputs before it sets the new inputs), ``e_k = r_k - n_k - y_k``,
``[x_c+; u_k] = M_c [x_c; e_k]``, ``cmd_k = u_k + ff_k`` into the delay line, then RK4 with
the inputs ``[cmd_{k-d}; exo_k]`` held, the time set as the baseline sets it. The FMU's
derivatives and outputs through CasADi are bit-identical to its C calls through fmpy; the two
engines differ only in the rounding of the sums (numpy's BLAS against CasADi's own loops, in a
different order and with or without fused multiply-adds), which stays at a few ulps of the
signals in a stable loop; ``tests/test_fast_loop.py`` states and checks the tolerance.

The fast engine applies to a Model Exchange FMU that CasADi loads, whose states, inputs,
outputs and set parameters it sees under the same names, and that needs no
``CompletedIntegratorStep`` call (the baseline reacts to event or termination requests there).
:func:`fast_loop_unavailable` says why it does not apply; the simulator then runs the baseline
and records the reason.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
import numpy as np

from casapeak.exceptions import FMUCallError

__all__ = ["CasadiSampleLoop", "fast_loop_unavailable"]

log = logging.getLogger(__name__)


def _dae_builder(plant):
    import casadi

    return casadi.DaeBuilder("casapeak_plant", str(plant.unzip_dir))


def fast_loop_unavailable(plant, output_names: Sequence[str], input_names: Sequence[str]) -> str | None:
    """Why the CasADi engine cannot run this plant, or None when it can.

    Parameters
    ----------
    plant : casapeak.fmu.simulation.SimulationPlant
    output_names, input_names : sequence of str
        The measured outputs and every input the loop drives.
    """
    if plant.kind != "ModelExchange":
        return f"{plant.kind} FMU: the fast engine integrates a Model Exchange FMU's derivatives"
    if plant.needs_completed_integrator_step:
        return "the FMU needs CompletedIntegratorStep after every step, which the CasADi FMU import does not call"
    try:
        import casadi  # noqa: F401
    except ImportError as err:
        return f"casadi is not importable ({err})"
    try:
        dae = _dae_builder(plant)
    except Exception as err:  # noqa: BLE001 - CasADi raises RuntimeError for any FMU it cannot read
        return f"casadi.DaeBuilder cannot load the FMU ({str(err).splitlines()[0] if str(err) else type(err).__name__})"
    if list(dae.x()) != list(plant.state_names):
        return f"CasADi sees the states {list(dae.x())}, the FMU's description {list(plant.state_names)}"
    missing = ([n for n in input_names if n not in dae.u()] + [n for n in output_names if n not in dae.y()]
               + [n for n in plant.parameters if n not in dae.p()])
    if missing:
        return f"CasADi's import of the FMU does not expose {missing} as inputs, outputs or parameters"
    return None


class CasadiSampleLoop:
    """``mapaccum`` of the closed-loop sample over ``chunk`` samples.

    Parameters
    ----------
    plant : SimulationPlant
        Model Exchange, with :func:`fast_loop_unavailable` None.
    output_names : sequence of str
        Measured outputs, in loop-axis order.
    input_names : sequence of str
        Actuator inputs (loop-axis order) then exogenous inputs, as the baseline's input rows.
    h : float
        Sample period, s.
    substeps : int
        RK4 steps per sample.
    Mc : (nc + na, nc + na) ndarray
        ``[[A_c, B_c], [C_c, D_c]]`` of the discrete controllers.
    delay_samples : int
        Computation delay, samples: a command is applied that many samples after it is computed.
    chunk : int
        Samples per call.
    """

    def __init__(self, plant, output_names, input_names, h: float, substeps: int, Mc: np.ndarray,
                 delay_samples: int, chunk: int):
        import casadi as ca

        dae = _dae_builder(plant)
        na, nu = len(output_names), len(input_names)
        nx = len(dae.x())
        nc = Mc.shape[0] - na
        d = int(delay_samples)
        self.na, self.nu, self.nx, self.nc, self.d, self.chunk = na, nu, nx, nc, d, int(chunk)
        p_names = list(dae.p())
        p = np.array(dae.start(p_names), dtype=float) if p_names else np.zeros(0)
        for name, value in plant.parameters.items():
            p[p_names.index(name)] = value
        u_names = list(dae.u())
        # inputs the loop does not drive keep the values the instance holds after initialisation
        u_start = plant.get_reals([plant.variables[n] for n in u_names]) if u_names else np.zeros(0)
        y_names = list(dae.y())
        io = ["t", "x", "u", "p"] if p_names else ["t", "x", "u"]
        f_ode = dae.create("ode", io, ["ode"])
        f_y = dae.create("out", io, ["y"])
        P = ca.DM(p)

        def call(f, t, x, u):
            return f(t, x, u, P) if p_names else f(t, x, u)

        x = ca.MX.sym("x", nx)
        xc = ca.MX.sym("xc", nc)
        buf = ca.MX.sym("buf", d * na)
        u_prev = ca.MX.sym("u_prev", len(u_names))
        rn = ca.MX.sym("rn", na)
        ff = ca.MX.sym("ff", na)
        exo = ca.MX.sym("exo", nu - na)
        t = ca.MX.sym("t")
        y_all = call(f_y, t, x, u_prev)
        y = ca.vertcat(*[y_all[y_names.index(n)] for n in output_names])
        # block diagonal: the sparse product skips the structural zeros (adding an exact 0 changes no sum)
        z = ca.mtimes(ca.sparsify(ca.DM(Mc)), ca.vertcat(xc, rn - y))
        cmd = z[nc:] + ff
        applied = buf[:na] if d > 0 else cmd
        driven = dict(zip(input_names, ca.vertsplit(ca.vertcat(applied, exo))))
        u = ca.vertcat(*[driven[n] if n in driven else ca.MX(float(u_start[i])) for i, n in enumerate(u_names)])
        hs = h / substeps
        xs = x
        time_dependent = plant.time_dependent
        for j in range(substeps):
            ts = t + j * hs
            # the baseline sets the time once per step for a time-invariant model, at every
            # stage for a time-dependent one; the derivatives then see the same times
            t_mid, t_end = (ts + hs / 2, ts + hs) if time_dependent else (ts, ts)
            k1 = call(f_ode, ts, xs, u)
            k2 = call(f_ode, t_mid, xs + (hs / 2) * k1, u)
            k3 = call(f_ode, t_mid, xs + (hs / 2) * k2, u)
            k4 = call(f_ode, t_end, xs + hs * k3, u)
            xs = xs + (hs / 6) * k1 + (hs / 3) * k2 + (hs / 3) * k3 + (hs / 6) * k4
        buf_next = ca.vertcat(buf[na:], cmd) if d > 0 else buf
        acc = ca.vertcat(x, xc, buf, u_prev)
        acc_next = ca.vertcat(xs, z[:nc], buf_next, u)
        step = ca.Function("sample", [acc, ca.vertcat(rn, ff, exo, t)], [acc_next, ca.vertcat(y, cmd)])
        self.step = step
        self.run_chunk = step.mapaccum("chunk", self.chunk)
        self._u_start = u_start
        self.h = float(h)
        self.label = plant.path.name

    def initial(self, x0: np.ndarray) -> np.ndarray:
        """The accumulator at t = 0: plant states, zero controller states and delay line, the held inputs.

        Parameters
        ----------
        x0 : array_like
            The plant's initial states, in the DAE's state order.
        """
        return np.concatenate([np.asarray(x0, dtype=float), np.zeros(self.nc + self.d * self.na), self._u_start])

    def run(self, acc: np.ndarray, k0: int, rn: np.ndarray, ff: np.ndarray, exo: np.ndarray):
        """Samples ``k0 .. k0 + len(rn) - 1`` (at most ``chunk``) from accumulator ``acc``.

        Parameters
        ----------
        acc : ndarray
            The accumulator before sample ``k0`` (:meth:`initial`, or the one a previous call
            returned): plant states, controller states, delay line, held inputs.
        k0 : int
            Index of the first sample; its time is ``k0 * h`` s.
        rn, ff : (m, na) ndarray
            Reference minus noise (m or rad) and feedforward (N or N m) at the samples.
        exo : (m, nu - na) ndarray
            Exogenous inputs at the samples.

        Returns
        -------
        acc : ndarray
            The accumulator after the last sample.
        y : (m, na) ndarray
            Outputs at the samples (m or rad).
        cmd : (m, na) ndarray
            Commands computed at the samples (N or N m).

        Raises
        ------
        FMUCallError
            If CasADi's evaluation fails (naming the time span).
        """
        m = rn.shape[0]
        inputs = np.zeros((self.chunk, 2 * self.na + self.nu - self.na + 1))
        inputs[:m, :self.na] = rn
        inputs[:m, self.na:2 * self.na] = ff
        inputs[:m, 2 * self.na:-1] = exo
        inputs[:, -1] = (k0 + np.arange(self.chunk)) * self.h
        if m < self.chunk:   # the last chunk: padded with its last row, the padding's samples are dropped
            inputs[m:, :-1] = inputs[m - 1, :-1]
        try:
            accs, out = self.run_chunk(acc, inputs.T)
        except RuntimeError as err:
            raise FMUCallError(f"FMU {self.label} failed in the CasADi sample loop between t = {k0 * self.h:.6g} s "
                               f"and {(k0 + m) * self.h:.6g} s: {str(err).splitlines()[-1]}") from err
        accs = np.asarray(accs)
        out = np.asarray(out)
        return accs[:, m - 1].copy(), out[:self.na, :m].T, out[self.na:, :m].T

