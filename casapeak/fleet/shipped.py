"""The example fleet of the shipped stage FMU, written by ``casapeak init CONFIG --fleet``.

Eight machines drawn uniformly around the stage's nominal parameters (``fmus/stage_model.py``):
payload mass +-10 %, both flexible-mode frequencies +-5 %, the three cogging amplitudes +-20 %,
and the measured point's x/y offset from the centre of gravity +-2 mm (the sensor offsets);
six for the robust design, two held out to verify it. The bounds are computed from the FMU's
own start values, so the file stays true if the model's defaults change.
"""

from __future__ import annotations

from casapeak.config import SHIPPED_STAGE_FMU, default_config, dumps

__all__ = ["SHIPPED_TOLERANCES", "shipped_fleet_text", "N_VARIANTS", "N_HELD_OUT"]

N_VARIANTS, N_HELD_OUT = 8, 2

#: parameter -> ("relative", fraction) or ("absolute", half-width in the parameter's unit)
SHIPPED_TOLERANCES = {
    "mass_kg": ("relative", 0.10),
    "mode1_freq_hz": ("relative", 0.05),
    "mode2_freq_hz": ("relative", 0.05),
    "cogging_amp1_N": ("relative", 0.20),
    "cogging_amp2_N": ("relative", 0.20),
    "cogging_amp3_N": ("relative", 0.20),
    "meas_point_x_m": ("absolute", 2e-3),
    "meas_point_y_m": ("absolute", 2e-3),
}


def _start_values(fmu) -> dict[str, float]:
    from casapeak.fmu import check_archive

    return {v.name: float(v.start) for v in check_archive(fmu).description.variables
            if v.name in SHIPPED_TOLERANCES and isinstance(v.start, (int, float))}


def shipped_fleet_text(fmu=SHIPPED_STAGE_FMU, seed: int = 2026) -> str:
    """The fleet TOML of the shipped stage (see the module docstring).

    Parameters
    ----------
    fmu : str or Path, optional
        The stage FMU whose start values centre the distributions (default the shipped one);
        the fleet's study still names the shipped FMU.
    seed : int, optional
        Seed of the variants' draw and of the training / held-out split.

    Returns
    -------
    str
        The fleet configuration as TOML.

    Raises
    ------
    ConfigError
        If the FMU lacks a parameter of :data:`SHIPPED_TOLERANCES`.
    """
    start = _start_values(fmu)
    missing = sorted(set(SHIPPED_TOLERANCES) - set(start))
    if missing:
        from casapeak.exceptions import ConfigError

        raise ConfigError(f"{fmu}: the stage FMU lacks the fleet's parameters {missing}")
    base = default_config()
    # Small and runnable: the design uses the linearised FRD, so the identification experiment
    # (a comparison only) is off; the grid and the scan are the paper's.
    base["identification"]["enabled"] = False
    lines = ["# casapeak fleet: the shipped stage, 8 machines (6 training, 2 held out)",
             "# run: casapeak fleet THIS_FILE --out results/fleet --workers 2", "",
             "[fleet]", "variant_reports = false", "ship_fmu = false", "",
             "[split]", f"held_out_count = {N_HELD_OUT}", f"seed = {seed}", "",
             "[robust]", 'peak_frequency_hz = "auto"', "",
             "[[distributions]]", 'prefix = "stage"', f"count = {N_VARIANTS}", f"seed = {seed}", "",
             "[distributions.parameters]"]
    for name, (kind, width) in SHIPPED_TOLERANCES.items():
        x0 = start[name]
        half = abs(x0) * width if kind == "relative" else width
        note = f"+-{width:.0%} of {x0:g}" if kind == "relative" else f"+-{width:g} around {x0:g}"
        low, high = float(f"{x0 - half:.12g}"), float(f"{x0 + half:.12g}")
        lines.append(f'{name} = {{ distribution = "uniform", low = {low!r}, high = {high!r} }}  # {note}')
    lines.append("")
    study = dumps(base).splitlines()
    for line in study:  # every table header of the study under [study] (arrays of tables too)
        lines.append(f"[[study.{line[2:]}" if line.startswith("[[") else f"[study.{line[1:]}" if line.startswith("[")
                     else line)
    return "\n".join(lines) + "\n"
