"""C99 source of the exported realisations: one header and one source for all axes.

Per axis ``A`` (its name made a C identifier)::

    typedef struct { T s1[N]; T s2[N]; } casapeak_A_state;
    void casapeak_A_init(casapeak_A_state *s);
    double casapeak_A_step(casapeak_A_state *s, double u);        /* every precision */
    float casapeak_A_step_f32(casapeak_A_state *s, float u);      /* precision float */
    int32_t casapeak_A_step_q31(casapeak_A_state *s, int32_t u);  /* precision q31 */

``T`` is ``double``, ``float`` or ``int64_t`` (Q31 states). ``casapeak_A_step`` of a float or Q31
realisation converts its argument (to float by rounding; to Q31 as a fraction of full scale,
rounded to nearest by ``lrint`` and saturated) and the result back. One call is one sample.
The arithmetic is :meth:`casapeak.export.realisation.Realisation.simulate`'s, operation for
operation, so a compiler that follows C99 without contracting ``a * b + c`` (``-std=c99``; GCC
then uses ``-ffp-contract=off``) gives the same bits. The Q31 form shifts negative ``int64_t``
right, which C99 leaves to the implementation; GCC, Clang and the usual embedded compilers shift
arithmetically.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

import numpy as np

from casapeak.exceptions import SpecificationError
from casapeak.export.realisation import Q_COEFF_BITS, Realisation

__all__ = ["HEADER_NAME", "SOURCE_NAME", "c_identifier", "c_sources"]

HEADER_NAME = "casapeak_filters.h"
SOURCE_NAME = "casapeak_filters.c"


def c_identifier(axis: str) -> str:
    """``axis`` as a C identifier fragment (other characters become ``_``; a leading digit gets ``_``).

    Parameters
    ----------
    axis : str
        The axis name (``'x'``, ``'theta_z'``, ``'y1'``).
    """
    name = re.sub(r"[^0-9A-Za-z_]", "_", str(axis))
    if not name or name[0].isdigit():
        name = "_" + name
    return name


def _literal(value, precision: str) -> str:
    if precision == "q31":
        return f"INT64_C({int(value)})"
    text = f"{float(np.float32(value)):.9g}" if precision == "float" else f"{float(value):.17g}"
    if not any(ch in text for ch in ".en"):  # "1" would be an int literal (and "1f" no literal at all)
        text += ".0"
    return text + ("f" if precision == "float" else "")


def _ctype(precision: str) -> str:
    return {"double": "double", "float": "float", "q31": "int64_t"}[precision]


def _step_body(name: str, r: Realisation) -> str:
    t = "float" if r.precision == "float" else "double"
    n = r.coefficients.shape[0]
    if r.precision == "q31":
        return f"""int32_t casapeak_{name}_step_q31(casapeak_{name}_state *s, int32_t u)
{{
    int64_t x = u;
    int i;
    for (i = 0; i < {n}; ++i) {{
        const int64_t *c = casapeak_{name}_coef[i];
        /* products of Q31 signals and Q2.30 coefficients are Q61 (below 2^62 in magnitude), so a
           difference of two fits int64_t; (p + 2^29) >> 30 rounds back to Q31 */
        int64_t y = casapeak_sat32(((c[0] * x + CASAPEAK_Q_HALF) >> {Q_COEFF_BITS}) + s->s1[i]);
        s->s1[i] = ((c[1] * x - c[3] * y + CASAPEAK_Q_HALF) >> {Q_COEFF_BITS}) + s->s2[i];
        s->s2[i] = (c[2] * x - c[4] * y + CASAPEAK_Q_HALF) >> {Q_COEFF_BITS};
        x = y;
    }}
    return (int32_t) x;
}}

double casapeak_{name}_step(casapeak_{name}_state *s, double u)
{{
    return (double) casapeak_{name}_step_q31(s, casapeak_q31_from_double(u)) / 2147483648.0;
}}
"""
    if r.structure == "df2t":
        inner = f"""        const {t} *c = casapeak_{name}_coef[i];
        {t} y = c[0] * x + s->s1[i];
        s->s1[i] = c[1] * x - c[3] * y + s->s2[i];
        s->s2[i] = c[2] * x - c[4] * y;
        x = y;"""
    else:
        inner = f"""        const {t} *c = casapeak_{name}_coef[i];
        {t} y = s->s1[i] + c[0] * x;
        {t} d1 = s->s2[i] - c[3] * s->s1[i] + c[1] * x;
        {t} d2 = c[2] * x - c[4] * s->s1[i];
        s->s1[i] = s->s1[i] + casapeak_{name}_delta * d1;
        s->s2[i] = s->s2[i] + casapeak_{name}_delta * d2;
        x = y;"""
    native = "step_f32" if r.precision == "float" else "step_native"
    body = f"""{"" if r.precision == "float" else "static "}{t} casapeak_{name}_{native}(casapeak_{name}_state *s, {t} u)
{{
    {t} x = u * casapeak_{name}_gain;
    int i;
    for (i = 0; i < {n}; ++i) {{
{inner}
    }}
    return x;
}}

double casapeak_{name}_step(casapeak_{name}_state *s, double u)
{{
    return (double) casapeak_{name}_{native}(s, ({t}) u);
}}
"""
    return body


def c_sources(realisations: Mapping[str, Realisation], notes: Mapping[str, str] | None = None) -> tuple[str, str]:
    """``(header, source)`` texts of the realisations, one per axis (module docstring).

    Parameters
    ----------
    realisations : mapping axis -> Realisation
        What each axis runs.
    notes : mapping axis -> str, optional
        A comment per axis (what the sections are, the stated error bound).
    """
    if not realisations:
        raise SpecificationError("no realisation to write as C; expected {axis: Realisation}")
    names = {a: c_identifier(a) for a in realisations}
    if len(set(names.values())) != len(names):
        raise SpecificationError(f"axis names {sorted(realisations)} give the same C identifier {names}")
    precisions = {r.precision for r in realisations.values()}
    fss = {r.sample_rate_hz for r in realisations.values()}
    if len(fss) != 1:
        raise SpecificationError(f"the axes run at different sample rates {sorted(fss)} Hz; expected one")
    fs = fss.pop()
    h = [f"/* {HEADER_NAME}: discrete filters exported by casapeak (C99); one call of *_step is one sample",
         f"   at {fs:g} Hz. Generated: do not edit, export again. */",
         "#ifndef CASAPEAK_FILTERS_H", "#define CASAPEAK_FILTERS_H", "", "#include <stdint.h>", "",
         f"#define CASAPEAK_SAMPLE_RATE_HZ {fs:.17g}", ""]
    c = [f"/* {SOURCE_NAME}: see {HEADER_NAME}. Generated by casapeak: do not edit, export again. */",
         f'#include "{HEADER_NAME}"', ""]
    if "q31" in precisions:
        c += ["#include <math.h>", "",
              f"#define CASAPEAK_Q_HALF (INT64_C(1) << {Q_COEFF_BITS - 1})", "",
              "static int64_t casapeak_sat32(int64_t v)", "{",
              "    return v > INT32_MAX ? INT32_MAX : (v < INT32_MIN ? INT32_MIN : v);", "}", "",
              "static int32_t casapeak_q31_from_double(double u)", "{",
              "    double v = u * 2147483648.0;", "    if (v >= 2147483647.0) return INT32_MAX;",
              "    if (v <= -2147483648.0) return INT32_MIN;", "    return (int32_t) lrint(v);", "}", ""]
    for axis, r in realisations.items():
        name, n, ct = names[axis], r.coefficients.shape[0], _ctype(r.precision)
        cols = ("b0, b1, b2, a1, a2" if r.structure == "df2t" else "beta2, gamma1, gamma0, alpha1, alpha0")
        note = (notes or {}).get(axis, "")
        h += [f"/* axis {axis}: {n} section(s), {r.structure} in {r.precision}" + (f"; {note}" if note else "") + " */",
              f"typedef struct {{ {ct} s1[{n}]; {ct} s2[{n}]; }} casapeak_{name}_state;",
              f"void casapeak_{name}_init(casapeak_{name}_state *s);",
              f"double casapeak_{name}_step(casapeak_{name}_state *s, double u);"]
        if r.precision == "float":
            h.append(f"float casapeak_{name}_step_f32(casapeak_{name}_state *s, float u);")
        if r.precision == "q31":
            h.append(f"int32_t casapeak_{name}_step_q31(casapeak_{name}_state *s, int32_t u);")
        h.append("")
        ctype = "int64_t" if r.precision == "q31" else ("float" if r.precision == "float" else "double")
        rows = ",\n".join("    {" + ", ".join(_literal(v, r.precision) for v in row) + "}"
                          for row in np.asarray(r.coefficients))
        c += [f"/* axis {axis}: rows [{cols}]" + (" in Q2.30" if r.precision == "q31" else "") + " */",
              f"static const {ctype} casapeak_{name}_coef[{n}][5] = {{\n{rows}\n}};"]
        if r.precision != "q31":
            c.append(f"static const {ctype} casapeak_{name}_gain = {_literal(r.gain, r.precision)};")
        if r.structure == "delta":
            c.append(f"static const {ctype} casapeak_{name}_delta = {_literal(r.delta, r.precision)};")
        c += ["", f"void casapeak_{name}_init(casapeak_{name}_state *s)", "{", "    int i;",
              f"    for (i = 0; i < {n}; ++i) {{", "        s->s1[i] = 0;", "        s->s2[i] = 0;", "    }", "}", "",
              _step_body(name, r)]
    h += ["#endif", ""]
    return "\n".join(h), "\n".join(c)
