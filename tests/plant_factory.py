"""Plants a stranger might bring: linear multi-mass FMUs with their own names, order, sizes and units.

Nothing here is shipped. :func:`build_mass_chain` exports, with CasADi's DaeBuilder (FMI 3.0 Model
Exchange), ``n`` masses in a chain: mass ``i`` (kg) driven by its own force, springs ``k_c``
between neighbours, a soft spring ``k_g`` and damper ``c_g`` to the ground, dampers ``c_c``
between neighbours. Each output is one mass's position in millimetres (``unit="mm"``, the value
``1000 x``), so the plant's gains are not the SI ones; inputs and outputs are declared in orders
of their own. :func:`chain_matrices` gives the same model's A, B, C, D by hand (the known answer).

Equations (SI inside, x in m, F in N)::

    m_i x_i'' = F_i - k_g x_i - c_g x_i' + sum_{j = i +- 1} (k_c (x_j - x_i) + c_c (x_j' - x_i'))
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class MassChain:
    """A chain plant: masses, couplings, and how it names and orders its signals.

    Parameters
    ----------
    masses_kg : tuple of float
    input_names, output_names : tuple of str
        ``input_names[i]`` drives mass ``i``; ``output_names[i]`` measures mass ``i`` (mm).
    input_order, output_order : tuple of int
        Declaration order in the model description (indices of masses).
    """

    masses_kg: tuple[float, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    input_order: tuple[int, ...] = ()
    output_order: tuple[int, ...] = ()
    k_c: float = 10.0                     # soft couplings (modes below 1 Hz): a decentralised loop per mass
    c_c: float = 0.5
    k_g: float = 2.0
    c_g: float = 0.5
    output_scale: float = 1000.0          # mm per m
    output_unit: str = "mm"
    extra: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.masses_kg)

    def pairs(self) -> list[str]:
        """``IN:OUT`` pairs (mass by mass), for ``casapeak init --pair``."""
        return [f"{i}:{o}" for i, o in zip(self.input_names, self.output_names)]


def chain_matrices(plant: MassChain):
    """Hand-derived A, B, C, D; states (x_0, v_0, x_1, v_1, ...), inputs and outputs by mass index."""
    n = plant.n
    K = np.zeros((n, n))
    Cd = np.zeros((n, n))
    for i in range(n):
        K[i, i] += plant.k_g
        Cd[i, i] += plant.c_g
        for j in (i - 1, i + 1):
            if 0 <= j < n:
                K[i, i] += plant.k_c
                K[i, j] -= plant.k_c
                Cd[i, i] += plant.c_c
                Cd[i, j] -= plant.c_c
    Minv = np.diag(1.0 / np.asarray(plant.masses_kg))
    A = np.zeros((2 * n, 2 * n))
    A[0::2, 1::2] = np.eye(n)
    A[1::2, 0::2] = -Minv @ K
    A[1::2, 1::2] = -Minv @ Cd
    B = np.zeros((2 * n, n))
    B[1::2, :] = Minv
    C = np.zeros((n, 2 * n))
    C[:, 0::2] = plant.output_scale * np.eye(n)
    return A, B, C, np.zeros((n, n))


def build_mass_chain(folder: Path, name: str, plant: MassChain) -> Path:
    """Export ``plant`` with casadi.DaeBuilder as an FMI 3.0 ME FMU ``folder/name.fmu``."""
    import casadi as ca

    from tests.fmu_factory import fmpy_headers

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n = plant.n
    in_order = plant.input_order or tuple(range(n))
    out_order = plant.output_order or tuple(range(n))
    dae = ca.DaeBuilder(name)
    x = [dae.add(f"q{i}", "local", "continuous", dict(unit="m", start=0.0, initial="exact")) for i in range(n)]
    v = [dae.add(f"w{i}", "local", "continuous", dict(unit="m/s", start=0.0, initial="exact")) for i in range(n)]
    F = [None] * n
    for i in in_order:
        F[i] = dae.add(plant.input_names[i], "input", dict(unit="N", description=f"force on mass {i}"))
    for i in range(n):
        coupling = 0
        for j in (i - 1, i + 1):
            if 0 <= j < n:
                coupling = coupling + plant.k_c * (x[j] - x[i]) + plant.c_c * (v[j] - v[i])
        dae.eq(dae.der(x[i]), v[i])
        dae.eq(dae.der(v[i]), (F[i] - plant.k_g * x[i] - plant.c_g * v[i] + coupling) / plant.masses_kg[i])
    for i in out_order:
        y = dae.add(plant.output_names[i], "output", "continuous",
                    dict(unit=plant.output_unit, description=f"position of mass {i}"))
        dae.eq(y, plant.output_scale * x[i])
    with contextlib.chdir(folder):
        files = dae.export_fmu(dict(no_warning=True))
        files = dae.compile_fmu(files, dict(include_dirs=[fmpy_headers()]))
        out = dae.pack_fmu(files, dict(path=f"{name}.fmu"))
    return folder / Path(out).name


#: A 2x2 plant: Greek-letter names, inputs declared in the reverse order of the outputs, mm.
PLANT_2X2 = MassChain(masses_kg=(4.0, 1.5), input_names=("drive_alpha", "drive_beta"),
                      output_names=("enc_alpha", "enc_beta"), input_order=(1, 0), output_order=(0, 1))

#: A 3x3 plant: other names again, outputs declared out of order.
PLANT_3X3 = MassChain(masses_kg=(2.0, 3.0, 1.0), input_names=("u_left", "u_mid", "u_right"),
                      output_names=("pos_left_mm", "pos_mid_mm", "pos_right_mm"), input_order=(0, 1, 2),
                      output_order=(2, 0, 1))


def stranger_plants() -> dict[str, MassChain]:
    return {"chain2": PLANT_2X2, "chain3": PLANT_3X3}


def declared(plant: MassChain, what: str) -> Sequence[str]:
    names = plant.input_names if what == "inputs" else plant.output_names
    order = (plant.input_order if what == "inputs" else plant.output_order) or tuple(range(plant.n))
    return [names[i] for i in order]
