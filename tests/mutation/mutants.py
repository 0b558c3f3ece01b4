"""Hand-made mutants of the maths the design rests on, for ``tests/mutation/run_mutants.py``.

Each mutant is one wrong-maths edit of one exact snippet of a source file: a flipped sign, a
dropped term, min for max, an off-by-one at a band edge, a mirrored curve, a conjugate, a lost
factor of 2 pi. A mutant that the listed tests let pass is either a missing test (add one with an
independent reference) or an equivalent mutant (same numbers by construction; then ``equivalent``
says why and the runner counts it apart).

``tests/test_mutants_apply.py`` checks that every ``original`` occurs exactly once in its file and
that every mutated file still compiles, so the list cannot drift from the code.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Mutant", "MUTANTS", "MODULE_TESTS"]


@dataclass(frozen=True)
class Mutant:
    """One edit: ``original`` (found exactly once in ``file``) replaced by ``replacement``.

    Attributes
    ----------
    file : str
        Path relative to the repository root.
    original, replacement : str
        Exact source snippets.
    what : str
        The mathematical error the edit makes.
    equivalent : str
        Empty, or why the mutant gives the same numbers (then it is not expected to be killed).
    """

    file: str
    original: str
    replacement: str
    what: str
    equivalent: str = ""


#: The test files run against the mutants of each module (the tests that cover its maths).
MODULE_TESTS = {
    "casapeak/margins.py": ["tests/test_margins.py", "tests/test_design_problem.py"],
    "casapeak/spectrum.py": ["tests/test_spectrum.py"],
    "casapeak/design/problem.py": ["tests/test_design_problem.py", "tests/test_design_exact.py",
                                   "tests/test_global_check.py", "tests/test_free_frequency.py"],
    "casapeak/design/conditions.py": ["tests/test_design_problem.py", "tests/test_design_exact.py",
                                      "tests/test_global_check.py", "tests/test_free_frequency.py",
                                      "tests/test_conditions.py"],
    "casapeak/design/global_check.py": ["tests/test_global_check.py"],
    "casapeak/evaluate.py": ["tests/test_evaluate.py"],
    "casapeak/design/cccp.py": ["tests/test_cccp_modes.py", "tests/test_free_frequency.py"],
    "casapeak/design/global_bound.py": ["tests/test_global_bound.py"],
    "casapeak/controllers/designed.py": ["tests/test_designed_controllers.py"],
    "casapeak/controllers/designed_window.py": ["tests/test_designed_controllers.py"],
    "casapeak/carried_records.py": ["tests/test_carried_records.py"],
}

_M = "casapeak/margins.py"
_S = "casapeak/spectrum.py"
_P = "casapeak/design/problem.py"
_E = "casapeak/evaluate.py"
_G = "casapeak/design/global_check.py"
_C = "casapeak/design/cccp.py"
_B = "casapeak/design/global_bound.py"
_K = "casapeak/design/conditions.py"
_D = "casapeak/controllers/designed.py"
_W = "casapeak/controllers/designed_window.py"
_R = "casapeak/carried_records.py"

MUTANTS: list[Mutant] = [
    # --- casapeak/margins.py: crossings, margins, circle (eqs. 2-3), Gershgorin (eqs. 9-11) ----------
    Mutant(_M, "t = lm[k] / (lm[k] - lm[k + 1])", "t = lm[k + 1] / (lm[k] - lm[k + 1])",
           "gain crossover interpolated from the wrong end"),
    Mutant(_M, "gc_hz = np.exp(np.asarray(xs, dtype=float)[order]) / (2 * math.pi)",
           "gc_hz = np.exp(np.asarray(xs, dtype=float)[order]) / math.pi", "gain crossovers: factor 2 lost in Hz"),
    Mutant(_M, "np.remainder(np.degrees(np.asarray(phs, dtype=float)[order]), 360.0) - 180.0",
           "np.remainder(np.degrees(np.asarray(phs, dtype=float)[order]), 360.0) - 90.0",
           "phase margin measured from -90 deg"),
    Mutant(_M, "phs.append(ph[k] + t * (ph[k + 1] - ph[k]))", "phs.append(ph[k + 1] + t * (ph[k + 1] - ph[k]))",
           "phase at the gain crossover from the next grid point"),
    Mutant(_M, "q = (np.degrees(ph) + 180.0) / 360.0", "q = (np.degrees(ph) + 90.0) / 360.0",
           "phase crossovers at -90 deg"),
    Mutant(_M, "q = (np.degrees(ph) + 180.0) / 360.0", "q = (np.degrees(ph) - 180.0) / 360.0",
           "phase crossovers at +180 deg",
           equivalent="-180 and +180 deg are the same angle: q shifts by exactly 1, the crossings do not move"),
    Mutant(_M, "gm = -20.0 / math.log(10.0) * np.asarray(lms, dtype=float)[order]",
           "gm = 20.0 / math.log(10.0) * np.asarray(lms, dtype=float)[order]", "gain margin with the sign flipped"),
    Mutant(_M, "gm = -20.0 / math.log(10.0) * np.asarray(lms, dtype=float)[order]",
           "gm = -10.0 / math.log(10.0) * np.asarray(lms, dtype=float)[order]", "gain margin as a power ratio (10 log)"),
    Mutant(_M, "i = int(np.argmin(np.abs(gm)))", "i = int(np.argmax(np.abs(gm)))",
           "gain margin farthest from 0 dB instead of the closest"),
    Mutant(_M, "i = int(np.argmin(np.abs(pm)))", "i = int(np.argmax(np.abs(pm)))",
           "phase margin of largest magnitude instead of smallest"),
    Mutant(_M, "crossover_hz = float(gc_hz[0])", "crossover_hz = float(gc_hz[-1])",
           "bandwidth from the highest gain crossover instead of the lowest"),
    Mutant(_M, "d = np.abs(1.0 + L)", "d = np.abs(1.0 - L)", "modulus margin to +1 instead of -1"),
    Mutant(_M, "j = int(np.argmin(d))", "j = int(np.argmax(d))", "modulus margin: max instead of min"),
    Mutant(_M, "float(d[j]), float(w[j] / (2 * math.pi))", "float(d[j]), float(w[j])",
           "modulus margin frequency in rad/s labelled Hz"),
    Mutant(_M, "g = 10.0 ** (gm_db / 20.0)", "g = 10.0 ** (gm_db / 10.0)", "circle: dB read as a power ratio"),
    Mutant(_M, "den = 2.0 * g * (g * c - 1.0)", "den = 2.0 * g * (g * c + 1.0)", "circle (2)-(3): sign in the denominator"),
    Mutant(_M, "return (g * g - 1.0) / den,", "return (g * g + 1.0) / den,", "circle centre (2): sign of the 1"),
    Mutant(_M, "((g - 1.0) ** 2 + 2.0 * g * (1.0 - c)) / den", "((g - 1.0) ** 2 + g * (1.0 - c)) / den",
           "circle radius (3): factor 2 dropped"),
    Mutant(_M, "M = np.abs(r / diag[None, :, :])", "M = np.abs(r / diag[:, None, :])",
           "interaction (9): P_ij / P_ii instead of P_ij / P_jj"),
    Mutant(_M, "M[np.arange(n), np.arange(n), :] = 0.0", "M[np.arange(n), np.arange(n), :] = 1.0",
           "interaction (9): diagonal kept"),
    Mutant(_M, "return np.max(np.abs(ev), axis=1)", "return np.min(np.abs(ev), axis=1)",
           "interaction index (10): smallest eigenvalue instead of the spectral radius"),
    Mutant(_M, "return (f >= crossover_hz / 2.0) & (f < 2.0 * crossover_hz)",
           "return (f > crossover_hz / 2.0) & (f < 2.0 * crossover_hz)", "band (11): lower edge open"),
    Mutant(_M, "return (f >= crossover_hz / 2.0) & (f < 2.0 * crossover_hz)",
           "return (f >= crossover_hz / 2.0) & (f <= 2.0 * crossover_hz)", "band (11): upper edge closed"),
    Mutant(_M, "return (f >= crossover_hz / 2.0) & (f < 2.0 * crossover_hz)",
           "return (f >= crossover_hz / 3.0) & (f < 2.0 * crossover_hz)", "band (11): wrong lower edge"),
    Mutant(_M, "f = np.asarray(omega, dtype=float) / (2 * math.pi)", "f = np.asarray(omega, dtype=float)",
           "band (11): rad/s compared with Hz"),
    Mutant(_M, "np.abs(1.0 + L[mask]) - lam[mask] * np.abs(L[mask])",
           "np.abs(1.0 + L[mask]) + lam[mask] * np.abs(L[mask])", "Gershgorin clearance: sign of the radius"),

    # --- casapeak/spectrum.py: amplitude spectrum, d = S^-1 e (eq. 15), mapping onto the grid --------
    Mutant(_S, "scale = np.full(X.shape[1], 2.0 / w.sum())", "scale = np.full(X.shape[1], 1.0 / w.sum())",
           "one-sided amplitude: factor 2 dropped"),
    Mutant(_S, "scale[0] = 1.0 / w.sum()", "scale[0] = 2.0 / w.sum()", "DC bin doubled"),
    Mutant(_S, "if n % 2 == 0:\n        scale[-1] = 1.0 / w.sum()", "if n % 2 == 1:\n        scale[-1] = 1.0 / w.sum()",
           "Nyquist bin: even/odd record length swapped"),
    Mutant(_S, "value=X * scale[None, :]", "value=np.conj(X) * scale[None, :]", "spectrum conjugated (phase mirrored)"),
    Mutant(_S, "freq_hz=np.fft.rfftfreq(n, 1.0 / fs)", "freq_hz=np.fft.rfftfreq(n, 2.0 / fs)",
           "bin frequencies halved"),
    Mutant(_S, "Sinv = S.inv().interpolate(2 * np.pi * fb)", "Sinv = S.interpolate(2 * np.pi * fb)",
           "eq. (15): S e instead of S^-1 e"),
    Mutant(_S, "Sinv = S.inv().interpolate(2 * np.pi * fb)", "Sinv = S.inv().interpolate(np.pi * fb)",
           "eq. (15): S^-1 read at half the bin frequency"),
    Mutant(_S, 'd_bins = np.einsum("ijk,jk->ik", Sinv.response, eb)', 'd_bins = np.einsum("jik,jk->ik", Sinv.response, eb)',
           "eq. (15): transpose of S^-1"),
    Mutant(_S, 'd_bins = np.einsum("ijk,jk->ik", Sinv.response, eb)',
           'd_bins = np.einsum("ijk,jk->ik", np.conj(Sinv.response), eb)', "eq. (15): conjugate of S^-1"),
    Mutant(_S, "interp = np.interp(x_g, x_b, mag)", "interp = np.interp(f_grid, fb, mag)",
           "mapping linear in frequency instead of log-frequency"),
    Mutant(_S, "left_closer = (f_grid - fb[idx - 1]) <= (fb[idx] - f_grid)",
           "left_closer = (f_grid - fb[idx - 1]) >= (fb[idx] - f_grid)", "'nearest' takes the farther bin"),
    Mutant(_S, "edges = np.sqrt(f_grid[1:] * f_grid[:-1])", "edges = f_grid[1:]",
           "'band-max': each grid point's band shifted up by half a cell"),
    Mutant(_S, "out[k] = max(out[k], mag[i0[k]:i1[k]].max())", "out[k] = min(out[k], mag[i0[k]:i1[k]].max())",
           "'band-max' takes the smaller value"),
    Mutant(_S, "delta = 0.5 * (a - c) / den", "delta = 0.5 * (c - a) / den", "parabolic peak refinement mirrored"),
    Mutant(_S, "df = float(e_spec.freq_hz[1] - e_spec.freq_hz[0])", "df = float(e_spec.freq_hz[2] - e_spec.freq_hz[0])",
           "parabolic refinement in units of two bins"),

    # --- casapeak/design/conditions.py: the rows (24), (26), (28), written once for the problem and the margins
    Mutant(_K, "1.0, 0.0, loop.sigma, np.full", "1.0, 0.0, -loop.sigma, np.full", "circle row (24): centre at +sigma"),
    Mutant(_K, "np.full(np.size(loop.G), loop.r_m)", "np.full(np.size(loop.G), loop.sigma)",
           "circle row (24): sigma as the radius"),
    Mutant(_K, "Rows(np.nonzero(lam > 0)[0], 0.0, 1.0, 1.0, lam", "Rows(np.nonzero(lam > 0)[0], 1.0, 0.0, 1.0, lam",
           "Gershgorin row (26): |Fd| instead of |G Fn|"),
    Mutant(_K, "Rows(np.nonzero(lam > 0)[0], 0.0, 1.0, 1.0, lam", "Rows(np.nonzero(lam > 0)[0], 0.0, 1.0, 0.0, lam",
           "Gershgorin row (26): Fd dropped from 1 + L F"),
    Mutant(_K, "Rows(np.nonzero(lam > 0)[0],", "Rows(np.nonzero(lam >= 0)[0],",
           "Gershgorin rows kept outside the band (they read 0 <= |V|; the row set is what changes)"),
    Mutant(_K, "Rows(np.nonzero(d > 0)[0], 1.0, 0.0, 1.0", "Rows(np.nonzero(d > 0)[0], 0.0, 1.0, 1.0",
           "sensitivity row (28): |G Fn| instead of |Fd| (T instead of S)"),
    Mutant(_K, "block[:, 6], block[:, 7] = r.w0[idx], r.w1[idx]", "block[:, 6], block[:, 7] = r.w1[idx], r.w0[idx]",
           "W0 and W1 swapped (alpha on the stability rows)"),

    # --- casapeak/design/problem.py: eq. (1) in the rows
    Mutant(_P, "fd = _cmul(fd, (real, 2 * w0n * spec.eta_max * b1 * wk * sc))",
           "fd = _cmul(fd, (real, 2 * w0n * b1 * wk * sc))", "eta not unscaled from the solver coordinate"),
    Mutant(_P, "real = (w0n ** 2 * a0 - wk ** 2) * sc", "real = (w0n ** 2 * a0 + wk ** 2) * sc", "eq. (1): sign of s^2"),
    Mutant(_P, "fn = _cmul(fn, (real, 2 * w0n * a1 * wk * sc))", "fn = _cmul(fn, (real, w0n * a1 * wk * sc))",
           "eq. (1): factor 2 dropped in the numerator damping"),
    Mutant(_P, "fd = _cmul(fd, (real, 2 * w0n * spec.eta_max * b1 * wk * sc))",
           "fd = _cmul(fd, (real, -2 * w0n * spec.eta_max * b1 * wk * sc))",
           "eq. (1): denominator conjugated (unstable filter)"),
    Mutant(_P, "x_of_q += [(w0 / w0n) ** 2, rho * w0 / w0n, etas * w0 / w0n]",
           "x_of_q += [(w0 / w0n) ** 2, rho, etas * w0 / w0n]",
           "eq. (1): numerator damping at the nominal w0, not the free one"),
    Mutant(_P, "return np.array([[-rho / (2 * x0), 1 / r, 0.0]", "return np.array([[rho / (2 * x0), 1 / r, 0.0]",
           "free w0: chain rule d rho / d x0 with the wrong sign"),
    Mutant(_P, "                        c[:, k] -= c[:, k - ((k // 4 ** j) % 4) * 4 ** j]",
           "                        c[:, k] += c[:, k - ((k // 4 ** j) % 4) * 4 ** j]",
           "free w0: multi-affine coefficients with the wrong sign"),
    Mutant(_P, "sc = 1.0 / (ca.fabs(w0n ** 2 - wk ** 2) + w0n * wk)", "sc = 1.0 / (w0n ** 2 - wk ** 2 + w0n * wk)",
           "row scale without the absolute value (negative above 1.6 w0)",
           equivalent="every row is homogeneous in (Fn, Fd): a negative scale multiplies U and V by the same "
                      "real number and |U|, |V| by its modulus, so no ratio moves"),
    Mutant(_P, "gfn = _cmul((d[0], d[1]), fn)", "gfn = _cmul((d[0], -d[1]), fn)", "rows use conj(G)"),
    Mutant(_P, "V = _cadd(gfn, _cscale(d[5], fd))", "V = _cadd(gfn, _cscale(-d[5], fd))", "V = G Fn - Fd"),
    Mutant(_P, "return (a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0])",
           "return (a[0] * b[0] + a[1] * b[1], a[0] * b[1] + a[1] * b[0])", "complex product: sign of Im*Im"),
    Mutant(_P, "return (a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0])",
           "return (a[0] * b[0] - a[1] * b[1], a[0] * b[1] - a[1] * b[0])", "complex product: a conj(b)-like imag"),
    Mutant(_P, "a = np.abs(V[r]) / (self.row_w1[r] * np.abs(U[r]))", "a = np.abs(U[r]) / (self.row_w1[r] * np.abs(V[r]))",
           "alpha* (28 solved for alpha) inverted"),
    Mutant(_P, "if not stab <= 1.0:\n                return 0.0, False", "if stab <= 1.0:\n                return 0.0, False",
           "alpha* refuses the feasible and accepts the infeasible"),
    Mutant(_P, "return self.row_w0 + float(alpha) * self.row_w1", "return self.row_w0 - float(alpha) * self.row_w1",
           "W(alpha) with alpha subtracted"),
    Mutant(_P, "st = np.sqrt(np.max(aU2, axis=0))", "st = np.sqrt(np.min(aU2, axis=0))",
           "batch stability margin from the best row instead of the worst"),
    Mutant(_P, "return np.sqrt(np.min(aV2 / (self.row_w1[rows, None] ** 2 * aU2), axis=0))",
           "return 0.5 * np.sqrt(np.min(aV2 / (self.row_w1[rows, None] ** 2 * aU2), axis=0))",
           "screening bound of alpha* halved (no longer an upper bound)"),
    Mutant(_G, "keep = ~(self.ap.batch_alpha_bound(Q, self.bound_rows) < level)",
           "keep = ~(self.ap.batch_alpha_bound(Q, self.bound_rows) < 2.0 * level)",
           "global search screens out points that may reach the level"),
    Mutant(_P, "cUe[:, 0] = 0.0", "cUe[:, 0] *= 1.0", "multilinear U: constant counted twice"),
    Mutant(_P, "c[:, m] -= c[:, m ^ bit]", "c[:, m] += c[:, m ^ bit]", "Moebius transform with the wrong sign"),
    Mutant(_P, "self._affine = (U0 - small_matvec(JU, q0), JU,", "self._affine = (U0 + small_matvec(JU, q0), JU,",
           "affine fast path: constant of U with the wrong sign"),
    Mutant(_P, 'F = F * PeakFilter(p["freq_hz"], p["rho"], p["eta"]).frequency_response(self.omega)',
           'F = F / PeakFilter(p["freq_hz"], p["rho"], p["eta"]).frequency_response(self.omega)',
           "reported L F with the filter inverted"),

    # --- casapeak/design/cccp.py: the paper's procedure, a free w0's bounds ------------------------------
    Mutant(_C, "start = b.q0 if b.paper else b.q_ok", "start = b.q_ok", "paper mode: tests start from the best point"),
    Mutant(_C, "certificates = certificates and not paper", "certificates = certificates",
           "paper mode: certificates raise alpha_ok"),
    Mutant(_C, "self.x[1] >= self.tangent[0] + self.tangent[1] * self.x[0]]", "self.x[1] >= 0]",
           "free w0: rho >= rho_min dropped from the convex step"),
    Mutant(_C, "    return INNER_TOL * max(1.0, abs(float(t)))", "    return INNER_TOL",
           "inner-approximation check absolute (broken by the solver's relative accuracy)"),

    # --- casapeak/design/global_bound.py: the vertex bound ----------------------------------------------
    Mutant(_B, "vmax = np.sqrt(np.max(aV2.reshape(rows.size, nb, nc), axis=2))",
           "vmax = np.sqrt(np.min(aV2.reshape(rows.size, nb, nc), axis=2))", "max |V| over a box from its best vertex"),
    Mutant(_B, "infeasible = np.any(ap.row_w0[circle_rows, None] * umin[ns:, None] > vmax[ns:], axis=0)",
           "infeasible = np.any(ap.row_w0[circle_rows, None] * umin[ns:, None] < vmax[ns:], axis=0)",
           "circle pruning reversed (feasible boxes cut)"),

    # --- casapeak/evaluate.py: eq. (30) T = (I + P F C)^-1 (I + P C) ----------------------------------
    Mutant(_E, "M = Dd + PC * Fn[None, :, :]", "M = Dd + PC * Fd[None, :, :]", "eq. (30): F dropped from I + P F C"),
    Mutant(_E, "np.moveaxis(I + PC, -1, 0)", "np.moveaxis(I - PC, -1, 0)", "eq. (30): I - P C"),
    Mutant(_E, "return np.moveaxis(X, 0, -1) * Fd[:, None, :]", "return np.moveaxis(X, 0, -1) * Fn[:, None, :]",
           "eq. (30): Fn instead of Fd in front"),
    Mutant(_E, "return np.moveaxis(X, 0, -1) * Fd[:, None, :]", "return np.moveaxis(X, 0, -1) * Fd[None, :, :]",
           "eq. (30): Fd multiplied on the right (columns) instead of the left (rows)"),
    Mutant(_E, "PC = P * Cd[None, :, :]", "PC = P * Cd[:, None, :]", "eq. (30): C P instead of P C"),
    Mutant(_E, "Fn[i] *= nr + 1j * ni", "Fn[i] *= nr - 1j * ni", "filter numerator conjugated"),
    Mutant(_E, "Fd[i] *= dr + 1j * di", "Fd[i] *= dr - 1j * di", "filter denominator conjugated"),
    Mutant(_E, "T[:, :, 0] = np.eye(x.shape[0])", "T[:, :, 0] = 0.0", "eq. (30) at DC: T(0) = 0 instead of I"),
    Mutant(_E, "T[:, :, 1:] = transfer(2 * np.pi * f[1:])", "T[:, :, 1:] = transfer(f[1:])",
           "T evaluated at Hz read as rad/s"),
    Mutant(_E, 'Y = np.einsum("ijk,jk->ik", T, X)', 'Y = np.einsum("jik,jk->ik", T, X)', "eq. (30): transpose of T"),
    Mutant(_E, "return np.fft.irfft(Y, n=n_t, axis=1)", "return np.fft.irfft(np.conj(Y), n=n_t, axis=1)",
           "steady state time-reversed (conjugate spectrum)"),
    Mutant(_E, "D[:n, :n], w, input_delay_s=delay)", "D[:n, :n], w, input_delay_s=0.0)",
           "loop delay dropped from T"),
    Mutant(_E, "100.0 * (self.p2p_with[a] - v) / v", "100.0 * (self.p2p_with[a] - v) / self.p2p_with[a]",
           "Table 1 change relative to the filtered value"),
    Mutant(_E, "n = int(round(k / freq_hz / dt_s))", "n = int(round(k / freq_hz / dt_s)) + 1",
           "whole-periods window one sample too long"),
    Mutant(_E, "return np.max(x, axis=-1) - np.min(x, axis=-1)", "return np.max(x, axis=-1) - np.mean(x, axis=-1)",
           "peak-to-peak from the mean"),

    # --- casapeak/controllers/designed.py, designed_window.py: the joint problem, the damped transform --
    Mutant(_D, "        rows += frows", "        pass", "joint problem: the rows of the loop with its filters dropped"),
    Mutant(_D, "out = _cmul(out, _cdiv(_quadratic(sr, si, rhos[j] * w0, w0), _quadratic(sr, si, f.eta * w0, w0)))",
           "out = _cmul(out, _cdiv(_quadratic(sr, si, f.eta * w0, w0), _quadratic(sr, si, rhos[j] * w0, w0)))",
           "peak filter inverted (a notch) in the joint problem"),
    Mutant(_D, "    inv_s = _cdiv((1.0, 0.0), (sr, si))", "    inv_s = _cdiv((1.0, 0.0), (sr, -si))",
           "integral term conjugated (+j ki / w)"),
    Mutant(_W, "    sigma = damping_for(x.size, dt) if damped else 0.0", "    sigma = 0.0",
           "window prediction undamped (wrap-around of slow loops)"),
    Mutant(_W, "        return e * self._undamp", "        return e",
           "damped transform not undone"),

    # --- casapeak/carried_records.py: e_new = (I + P C_new)^-1 (I + P C_old) e_old -----------------------
    Mutant(_R, "    return np.moveaxis(np.linalg.solve(A, B), 0, -1)",
           "    return np.moveaxis(B @ np.linalg.inv(A), 0, -1)", "loop ratio in the wrong order (B A^-1)"),
    Mutant(_R, "    A = eye + H * c_new.T[:, None, :]", "    A = eye + H * c_new.T[:, :, None]",
           "C P instead of P C in the new loop"),
    Mutant(_R, 'return np.fft.irfft(np.einsum("ijk,jk->ik", Rb, E), n_fft, axis=1)',
           'return np.fft.irfft(np.einsum("jik,jk->ik", Rb, E), n_fft, axis=1)', "transpose of R applied"),
]
