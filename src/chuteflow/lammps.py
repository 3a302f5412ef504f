"""The same model under LAMMPS: data file and input deck (groundwork of the LAMMPS backend).

The deck uses ``pair_style gran/hooke/history`` (kt NULL = 2/7 kn, gamma_t given explicitly),
``fix freeze`` for the base (so that m_eff = m against it, as in SPEC §2), ``fix gravity chute``
and, for A > 0, the Gaussian well of eq. 6 as a ``pair_style table`` overlay.
The one difference that remains: the Coulomb cap in gran/hooke/history sees only the elastic +
damping normal force, not the cohesive one (SPEC §3).
"""

from __future__ import annotations

import io
import math
import shutil
from pathlib import Path

import numpy as np

from .config import ContactConfig
from .engine import Simulation
from .io import atomic_write_text

RHO_SPHERE = 6.0 / math.pi  # density of a grain of mass 1 and diameter 1


def lmp_executable() -> str:
    """Path of the ``lmp`` binary of the pip ``lammps`` package, or a clear error."""
    exe = shutil.which("lmp")
    if exe is None:
        raise RuntimeError(
            "LAMMPS is not installed: pip install lammps mpich (the 'lmp' binary must be on "
            "PATH and libmpi on the library path)"
        )
    return exe


def write_data(sim: Simulation, path: str | Path, zpad: float = 2.0) -> None:
    """LAMMPS data file (atom_style sphere): type 1 flowing, type 2 frozen base."""
    x = sim.positions
    v = sim.velocities
    w = sim.angular_velocities
    fr = sim.frozen
    n = x.shape[0]
    zlo = float(x[:, 2].min()) - zpad
    zhi = float(x[:, 2].max()) + zpad
    lines = [
        "chuteflow state",
        "",
        f"{n} atoms",
        "2 atom types",
        "",
        f"0 {sim.box[0]:.16g} xlo xhi",
        f"0 {sim.box[1]:.16g} ylo yhi",
        f"{zlo:.16g} {zhi:.16g} zlo zhi",
        "",
        "Atoms # sphere",
        "",
    ]
    typ = np.where(fr, 2, 1)
    ids = np.arange(1, n + 1)
    buf_a, buf_v = io.StringIO(), io.StringIO()
    np.savetxt(buf_a, np.column_stack([ids, typ, np.ones(n), np.full(n, RHO_SPHERE), x]),
               fmt=["%d", "%d", "%d"] + ["%.16g"] * 4)  # fmt: skip
    np.savetxt(buf_v, np.column_stack([ids, v, w]), fmt=["%d"] + ["%.16g"] * 6)
    text = "\n".join(lines) + "\n" + buf_a.getvalue() + "\nVelocities\n\n" + buf_v.getvalue()
    atomic_write_text(path, text)


def write_cohesion_table(contact: ContactConfig, path: str | Path, dr: float = 2e-5,
                         r_lo: float = 0.9) -> tuple[int, float]:  # fmt: skip
    """Gaussian well of eq. 6 as a LAMMPS pair table (keyword COHESION); returns (N, r_hi)."""
    r_hi = 1.0 + contact.rc_value
    nn = int(round((r_hi - r_lo) / dr)) + 1
    r = np.linspace(r_lo, r_hi, nn)
    delta = 1.0 - r
    A, l = contact.A, contact.l
    e = -A * np.exp(-(delta**2) / l**2)
    f = 2.0 * A * delta / l**2 * np.exp(-(delta**2) / l**2)
    body = "\n".join(f"{i + 1} {r[i]:.12f} {e[i]:.12e} {f[i]:.12e}" for i in range(nn))
    atomic_write_text(path, f"# Gaussian well, A = {A}, l = {l}\n\nCOHESION\nN {nn}\n\n{body}\n")
    return nn, r_hi


def input_deck(contact: ContactConfig, dt: float, theta: float, data: str, steps: int,
               skin: float = 0.15, table: str | None = None, table_n: int = 0,
               thermo_every: int = 1000) -> str:  # fmt: skip
    """LAMMPS input for the chute model on the state in ``data``."""
    gran = (
        f"gran/hooke/history {contact.kn:.16g} {contact.kt_value:.16g} {contact.gamma_n:.16g} "
        f"{contact.gamma_t:.16g} {contact.mu:.16g} 1"
    )
    if contact.A > 0 and table:
        pair = (
            f"pair_style hybrid/overlay {gran} table linear {table_n}\n"
            f"pair_coeff * * gran/hooke/history\n"
            f"pair_coeff * * table {table} COHESION {1.0 + contact.rc_value:.16g}\n"
        )
    else:
        pair = f"pair_style {gran}\npair_coeff * *\n"
    return f"""# chuteflow model (SPEC §2-4) under LAMMPS
units lj
atom_style sphere
boundary p p fm
newton off
comm_modify vel yes
read_data {data}
{pair}neighbor {skin} bin
neigh_modify delay 0 every 1 check yes exclude type 2 2
group flow type 1
group base type 2
fix integ flow nve/sphere
fix frz base freeze
fix grav flow gravity 1.0 chute {theta:.16g}
timestep {dt:.16g}
thermo {thermo_every}
thermo_style custom step time ke
run {steps}
"""
