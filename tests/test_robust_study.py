"""A robust study (studies/robust_mass.toml at reduced size): one filter for the shipped stage at
20, 25 and 30 kg moving mass, checked in numpy from the exported design data (paper eqs. 1, 9-10,
20-22), its price of robustness, the robust filter evaluated on each plant, resume, config errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from casapeak import pipeline
from casapeak.config import REPO_ROOT, load_config
from casapeak.exceptions import ConfigError

STUDY = REPO_ROOT / "studies" / "robust_mass.toml"
PLANTS = {"mass_25kg": 25.0, "mass_20kg": 20.0, "mass_30kg": 30.0}


def _small(config, folder: Path):
    return config.with_values({"grid.n": 200, "scan.constant_velocity_s": 0.6, "identification.enabled": False,
                               "output": {"folder": str(folder), "progress": False}})


@pytest.fixture(scope="module")
def robust_run(tmp_path_factory):
    config = _small(load_config(STUDY), tmp_path_factory.mktemp("robust") / "run")
    result = pipeline.run_study(config, report=False, log=lambda _msg: None)
    return config, Path(config.output.folder), result


def _folders(out: Path) -> dict[str, Path]:
    return {"mass_25kg": out, "mass_20kg": out / "variants" / "mass_20kg", "mass_30kg": out / "variants" / "mass_30kg"}


def _exported(out: Path):
    doc = json.loads((out / "design_export" / "design.json").read_text())
    with np.load(out / "design_export" / "design_data.npz") as z:
        arrays = {k: z[k] for k in z.files}
    return doc, arrays


def _numpy_loop(arrays: dict, v: int, i: int):
    """``G = P_ii C_i`` and the Gershgorin index of eq. (10) of plant ``v``, from the exported arrays."""
    P = arrays[f"plant{v}_re"] + 1j * arrays[f"plant{v}_im"]
    C = arrays[f"controllers{v}_re"] + 1j * arrays[f"controllers{v}_im"]
    G = P[i, i] * C[i, i]
    M = np.abs(P / np.diagonal(P, axis1=0, axis2=1).T[None, :, :])   # eq. (9): |P_ij / P_jj|
    for k in range(P.shape[0]):
        M[k, k] = 0.0
    lam = np.max(np.abs(np.linalg.eigvals(np.moveaxis(M, -1, 0))), axis=1)
    return G, lam


def _numpy_filter(w: np.ndarray, params: list[dict]):
    """``Fn``, ``Fd`` of eq. (1), products over the axis's filters."""
    Fn, Fd = np.ones(w.size, complex), np.ones(w.size, complex)
    for p in params:
        w0 = 2 * np.pi * p["freq_hz"]
        Fn = Fn * (w0**2 - w**2 + 2j * p["rho"] * w0 * w)
        Fd = Fd * (w0**2 - w**2 + 2j * p["eta"] * w0 * w)
    return Fn, Fd


def _crossover_hz(G: np.ndarray, w: np.ndarray) -> float:
    """First |G| = 1 crossing, interpolated in log |G| against log w."""
    k = int(np.nonzero(np.abs(G) < 1)[0][0])
    lg = np.log(np.abs(G[k - 1:k + 1]))
    return float(np.exp(np.interp(0.0, lg[::-1], np.log(w[k - 1:k + 1])[::-1])) / (2 * np.pi))


def _margins(doc: dict, arrays: dict, v: int, alpha: float, d_abs: np.ndarray) -> dict:
    """Worst ``1 - W|U|/|V|`` of (20), (21), (22) on plant ``v`` for the exported robust filter."""
    axis = doc["axes"][0]
    w = arrays["omega_rad_s"]
    G, lam = _numpy_loop(arrays, v, list(arrays["axis_names"]).index(axis["axis"]))
    Fn, Fd = _numpy_filter(w, axis["chosen"]["params"])
    fc = _crossover_hz(G, w)
    assert fc == pytest.approx(axis["variants"][v]["crossover_hz"], rel=1e-2)
    lo, hi = doc["settings"]["band_factors"]
    band = (w / (2 * np.pi) >= lo * fc) & (w / (2 * np.pi) < hi * fc)
    V = G * Fn + Fd
    return {"circle": np.min(1 - doc["r_m"] * np.abs(Fd) / np.abs(G * Fn + doc["sigma"] * Fd)),
            "gershgorin": np.min(1 - lam[band] * np.abs(G * Fn)[band] / np.abs(V)[band]),
            "sensitivity": np.min(1 - alpha * d_abs * np.abs(Fd) / np.abs(V)),
            "alpha_star": float(np.min(np.abs(V) / (d_abs * np.abs(Fd))))}


def test_each_plant_is_its_own_study_with_its_mass(robust_run):
    _, out, _ = robust_run
    scans = {}
    for name, folder in _folders(out).items():
        plant = json.loads((folder / "plant.json").read_text())
        assert plant["parameter_values"]["mass_kg"] == PLANTS[name]
        scans[name] = json.loads((folder / "scan.json").read_text())["peak_to_peak"]["x"]
        assert json.loads((folder / "manifest.json").read_text())["status"] == "complete"
    # F = m a: the lighter stage moves more under the same cogging force
    assert scans["mass_20kg"] > scans["mass_25kg"] > scans["mass_30kg"]


def test_robust_filter_satisfies_20_to_22_on_every_plant(robust_run):
    _, out, _ = robust_run
    doc, arrays = _exported(out)
    assert doc["variant_count"] == 3 and doc["metadata"]["plants"] == list(PLANTS)
    # the envelope of the plants' own |d| (each spectrum stage's eq. 15): the design grid is the
    # config's grid with the error spectrum's FFT bins added, where |d| is known exactly; at the
    # config's points it is the spectrum stages' envelope up to their interpolation of S^-1
    # between grid points (the design forms S^-1 at the bins themselves)
    spectra = {n: np.load(f / "spectrum.npz") for n, f in _folders(out).items()}
    grid = next(iter(spectra.values()))["d_omega"]
    at_grid = np.searchsorted(arrays["omega_rad_s"], grid)
    np.testing.assert_allclose(arrays["omega_rad_s"][at_grid], grid, rtol=1e-12)
    own_d = {n: z["d_abs"][0] for n, z in spectra.items()}
    np.testing.assert_allclose(arrays["disturbance_abs"][0][at_grid], np.max(np.vstack(list(own_d.values())), axis=0),
                               rtol=1e-3)
    bins = next(iter(spectra.values()))["e_freq_hz"]
    bins = bins[(bins >= grid[0] / (2 * np.pi)) & (bins <= grid[-1] / (2 * np.pi))]
    assert np.all(np.min(np.abs(arrays["omega_rad_s"][:, None] / (2 * np.pi) - bins[None, :]), axis=0) < 1e-9 * bins)
    envelope = arrays["disturbance_abs"][0]
    alpha = doc["axes"][0]["chosen"]["alpha"]
    margins = [_margins(doc, arrays, v, alpha, envelope) for v in range(3)]
    for m in margins:
        assert m["circle"] >= -1e-9 and m["gershgorin"] >= -1e-9 and m["sensitivity"] >= -1e-6, m
    # the bound is the largest: 1 % more alpha fails (22) on at least one plant
    assert min(_margins(doc, arrays, v, alpha * 1.01, envelope)["sensitivity"] for v in range(3)) < 0


def test_price_of_robustness(robust_run):
    _, out, result = robust_run
    doc, arrays = _exported(out)
    table = json.loads((out / "robustness.json").read_text())
    alpha = table["alpha"]["x"]
    assert alpha == doc["axes"][0]["chosen"]["alpha"] == result.robustness["alpha"]["x"]
    assert table["plant_order"] == doc["metadata"]["plants"] == list(PLANTS)
    for name, row in table["plants"].items():
        v = doc["metadata"]["plants"].index(name)          # the JSON table is sorted by name
        x = row["axes"]["x"]
        assert alpha <= x["own_alpha"], (name, alpha, x["own_alpha"])
        assert x["price_of_robustness"] == pytest.approx(alpha / x["own_alpha"], rel=1e-12)
        # the alpha the robust filter certifies on this plant against its own |d|, in numpy
        # its own |d| on the design grid (the config's points and the FFT bins), as the design stage kept it
        own_d = np.load(out / "design.npz")[f"x_own_d_abs_{v}"]
        expected = _margins(doc, arrays, v, alpha, own_d)["alpha_star"]
        assert x["robust_filter_alpha_own_d"] == pytest.approx(expected, rel=1e-9)
        assert expected >= alpha * (1 - 1e-9)       # its own |d| is inside the envelope


def test_the_robust_filter_is_evaluated_and_verified_on_every_plant(robust_run):
    _, out, _ = robust_run
    filters = json.loads((out / "design.json").read_text())["filters"]
    for name, folder in _folders(out).items():
        assert json.loads((folder / "design.json").read_text())["filters"] == filters
        verification = json.loads((folder / "verification.json").read_text())
        assert verification["filters"] == filters
        evaluation = json.loads((folder / "evaluation.json").read_text())
        assert evaluation["steady_state"]["change_percent"]["x"] < -50, name


def test_rerun_keeps_every_stage_and_the_report_runs(robust_run):
    config, out, first = robust_run
    before = {n: json.loads((f / "manifest.json").read_text()) for n, f in _folders(out).items()}
    again = pipeline.run_study(config, report=True, log=lambda _msg: None)
    for name, folder in _folders(out).items():
        kept = json.loads((folder / "manifest.json").read_text())
        for stage, entry in before[name]["stages"].items():
            assert kept["stages"][stage]["finished_unix"] == entry["finished_unix"], (name, stage)
    assert again.robustness == first.robustness
    assert [p.name for p in again.reports] == ["report.html"] and again.reports[0].stat().st_size > 0


def test_single_plant_config_is_written_without_a_robust_section(tmp_path):
    from casapeak.config import dumps
    from casapeak.results import config_sha256

    config = load_config(REPO_ROOT / "studies" / "paper.toml")
    assert "[robust]" not in dumps(config)
    robust = load_config(STUDY)
    assert "[robust]" in dumps(robust) and config_sha256(robust) != config_sha256(robust.with_values({"robust": config.robust.to_dict()}))


def test_robust_config_problems_are_reported_at_once(tmp_path):
    """The table's own problems, names against the [plant]'s FMU and against another FMU, all in one error."""
    base = STUDY.read_text().replace('fmu = "../fmus/stage6dof.fmu"', f'fmu = "{REPO_ROOT / "fmus" / "stage6dof.fmu"}"')
    other = REPO_ROOT / "fmus" / "twomass_fmi2.fmu"
    text = base.replace('''plants = [
    { name = "mass_20kg", parameters = { mass_kg = 20.0 } },
    { name = "mass_30kg", parameters = { mass_kg = 30.0 } },
]''', f'''plants = [
    {{ name = "mass_20kg", parameters = {{ mas_kg = 20.0 }} }},
    {{ name = "mass_20kg", parameters = {{ mass_kg = 30.0 }}, colour = "red" }},
    {{ name = "nowhere", fmu = "nowhere.fmu" }},
    {{ name = "bad name", parameters = {{ mass_kg = "heavy" }} }},
    {{ name = "two_mass", fmu = "{other}" }},
]''')
    path = tmp_path / "robust.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    problems = err.value.problems
    found = "\n".join(problems)
    assert "robust.plants[1].name: 'mass_20kg' is used already" in found
    assert "robust.plants[1].colour: unknown key" in found
    assert "robust.plants[3].name" in found and "robust.plants[3].parameters['mass_kg']: expected a finite number" in found
    # against the FMUs, although the table has problems of its own
    assert any(p.startswith("robust.plants[0].parameters['mas_kg']: the FMU has no parameter") for p in problems)
    assert any(p.startswith("robust.plants[2].fmu: no FMU file at") for p in problems)
    assert any(p.startswith("robust.plants[4] (two_mass), its FMU twomass_fmi2.fmu: plant.inputs[0]") for p in problems)
    # the [plant]'s own parameters are checked once, under plant.parameters, not again per plant
    assert not any("robust.plants[1].parameters" in p for p in problems)


def test_base_plants_own_design_is_the_single_plant_studys(robust_run, small_study):
    """The [plant] of the robust study is the reduced single-plant study of conftest (same settings,
    and its peak is the median of the three): its own design there is that study's design."""
    _, out, _ = robust_run
    single = json.loads((small_study / "design.json").read_text())
    table = json.loads((out / "robustness.json").read_text())
    base = table["plants"]["mass_25kg"]["axes"]["x"]
    # the same scan (to rounding: 1e-12 of the records, casapeak/scan engines) gives the same peak
    assert table["peak_frequency_hz"]["x"] == pytest.approx(single["filters"]["x"][0]["freq_hz"], rel=1e-12)
    assert base["own_alpha"] == pytest.approx(single["axes"]["x"]["chosen"]["alpha"], rel=1e-9)
    for own, ref in zip(base["own_filters"], single["filters"]["x"], strict=True):
        assert own["rho"] == pytest.approx(ref["rho"], rel=1e-6)
        assert own["freq_hz"] == pytest.approx(ref["freq_hz"], rel=1e-12)
