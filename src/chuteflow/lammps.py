"""The same model under LAMMPS: data file and input deck (groundwork of the LAMMPS backend).

The deck uses ``pair_style gran/hooke/history`` (kt NULL = 2/7 kn, gamma_t given explicitly),
``fix freeze`` for the base (so that m_eff = m against it, as in SPEC §2), ``fix gravity chute``
and, for A > 0, the Gaussian well of eq. 6 as a ``pair_style table`` overlay.
The one difference that remains: the Coulomb cap in gran/hooke/history sees only the elastic +
damping normal force, not the cohesive one (SPEC §3).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .config import Config, ContactConfig
from .constants import RHO_S
from .engine import Simulation
from .files import atomic_write_text


def _bin(name: str) -> str | None:
    # The pip packages put their programs beside this interpreter (a venv's or pyenv's bin),
    # which need not be on PATH.
    here = Path(sys.prefix) / "bin" / name
    return str(here) if here.exists() else shutil.which(name)


def lmp_executable() -> str:
    """Path of the ``lmp`` binary of the pip ``lammps`` package, or a clear error."""
    exe = _bin("lmp")
    if exe is None:
        raise RuntimeError(
            "LAMMPS is not installed: pip install 'chuteflow[lammps]' (the pip packages lammps "
            "and mpich)"
        )
    return exe


def _formats() -> Any:
    """``lammps.formats``, the pinned LAMMPS package's readers of its output files."""
    try:
        from lammps import formats
    except ImportError:
        raise RuntimeError("reading LAMMPS output needs the lammps package: pip install "
                           "'chuteflow[lammps]'") from None  # fmt: skip
    return formats


def lammps_available() -> bool:
    """True if the ``lmp`` binary of the pip ``lammps`` package can be found."""
    return _bin("lmp") is not None


def lammps_env() -> dict[str, str]:
    """Environment for ``lmp``: the pip ``mpich`` package's libmpi on the library path."""
    env = dict(os.environ)
    libdir = Path(sys.prefix) / "lib"
    env["LD_LIBRARY_PATH"] = f"{libdir}:{env.get('LD_LIBRARY_PATH', '')}"
    env["OMP_NUM_THREADS"] = "1"
    return env


def run_lammps(workdir: str | Path, deck: str, ranks: int = 1) -> str:
    """Run ``lmp -in deck`` in ``workdir`` (under ``mpirun -np ranks`` if ranks > 1); returns
    the log text."""
    cmd = [lmp_executable(), "-in", deck, "-log", "log.lammps", "-screen", "none"]
    if ranks > 1:
        cmd = [_bin("mpirun") or "mpirun", "-np", str(ranks)] + cmd
    res = subprocess.run(cmd, cwd=workdir, env=lammps_env(), capture_output=True, text=True)
    log = Path(workdir) / "log.lammps"
    text = log.read_text() if log.exists() else ""
    if res.returncode != 0:
        raise RuntimeError(f"LAMMPS failed ({res.returncode}):\n{res.stderr[-2000:]}\n"
                           f"{text[-2000:]}")  # fmt: skip
    return text


def thermo_table(log: str | Path) -> np.ndarray:
    """The thermo output of every run in a LAMMPS log file (``lammps.formats.LogFile``), its
    columns in thermo_style order, as one float array."""
    runs = _formats().LogFile(str(log)).runs
    if not runs:
        raise RuntimeError(f"{log}: no thermo output in the LAMMPS log")
    return np.vstack([np.column_stack([np.asarray(v, float) for v in r.values()])
                      for r in runs])  # fmt: skip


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
    np.savetxt(buf_a, np.column_stack([ids, typ, np.ones(n), np.full(n, RHO_S), x]),
               fmt=["%d", "%d", "%d"] + ["%.17g"] * 4)  # fmt: skip
    np.savetxt(buf_v, np.column_stack([ids, v, w]), fmt=["%d"] + ["%.17g"] * 6)  # exact doubles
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
               thermo_every: int = 1000, g: float = 1.0,
               outputs: tuple[str, ...] = ()) -> str:  # fmt: skip
    """LAMMPS input for the chute model on the state in ``data``: gravity of magnitude ``g``
    [g] tilted by ``theta`` [deg] (g = (sin theta, 0, -cos theta) g, SPEC §2); ``outputs``:
    commands (computes, fixes, dumps) placed before the thermo settings."""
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
    extra = "".join(f"{line}\n" for line in outputs)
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
fix grav flow gravity {g:.16g} chute {theta:.16g}
timestep {dt:.16g}
compute ke_flow flow ke
compute rot_flow flow erotate/sphere
{extra}thermo {thermo_every}
thermo_style custom step c_ke_flow c_rot_flow
thermo_modify norm no format float %.16g
run {steps}
"""


# --- a whole configuration under LAMMPS --------------------------------------------------------


def export(cfg: Config, outdir: str | Path, sim: Simulation | None = None) -> Path:
    """Write ``outdir/state.data``, ``in.chute`` (and ``cohesion.table`` for A > 0) for ``cfg``.

    The state is chuteflow's set-up (base, filling, settling, SPEC §5) tilted to theta, unless
    ``sim`` gives one. The deck runs ``run.steps`` steps with thermo output, LAMMPS text dumps
    every ``output.dump_every`` steps and z-binned profiles (``fix ave/chunk``, centre-counted
    density and velocity, one block per ``profile_window`` samples) in ``profile.txt``.
    """
    from .setup import build_chute, tilt

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    base_top = 0.0
    if sim is None:
        sim, info = build_chute(cfg)
        tilt(sim, cfg.run.theta)
        base_top = info["base_top"]
    write_data(sim, out / "state.data")
    c = cfg.contact
    tn, table = 0, None
    if c.A > 0:
        tn, _ = write_cohesion_table(c, out / "cohesion.table")
        table = "cohesion.table"
    o = cfg.output
    extra = [
        f"compute bins flow chunk/atom bin/1d z 0.0 {o.profile_dz:.16g} units box",
        f"fix prof flow ave/chunk {o.sample_every} {o.profile_window} "
        f"{o.sample_every * o.profile_window} bins density/mass vx vz file profile.txt",
    ]
    if o.dump_every:
        (out / "dumps").mkdir(exist_ok=True)
        extra.append(f"dump snap all custom {o.dump_every} dumps/dump.*.lammpstrj id type x y z "
                     "ix iy iz vx vy vz omegax omegay omegaz fx fy fz radius")  # fmt: skip
    deck = input_deck(c, cfg.run.dt, cfg.run.theta, "state.data", cfg.run.steps,
                      skin=cfg.engine.skin, table=table, table_n=tn,
                      thermo_every=o.thermo_every, outputs=tuple(extra))  # fmt: skip
    header = (
        f"# exported by chuteflow from preset {cfg.preset!r}; base top at z = {base_top:.6g} d\n"
        "# Differs from chuteflow in one point: the Coulomb cap of gran/hooke/history sees only\n"
        "# the elastic + damping normal force, not the cohesive one (SPEC §3).\n"
    )
    atomic_write_text(out / "in.chute", header + deck)
    atomic_write_text(out / "config.toml", cfg.to_toml())
    atomic_write_text(out / "base_top.txt", f"{base_top:.10g}\n")
    return out


def read_ave_chunk(path: str | Path) -> list[dict[str, np.ndarray]]:
    """Blocks of a 1-d ``fix ave/chunk`` file (``lammps.formats.AvgChunkFile``): one dict per
    output step, {"step", "Coord1", "Ncount", and the averaged quantities ("density/mass",
    "vx", ...)}, each an array over the chunks."""
    f = _formats().AvgChunkFile(str(path))
    names = [k for k in f.chunks[0] if k not in ("id", "coord", "ncount")] if f.chunks else []
    blocks = []
    for t, step in enumerate(f.timesteps):
        b: dict[str, Any] = {"step": int(step),
                             "Coord1": np.array([c["coord"][t][0] for c in f.chunks]),
                             "Ncount": np.array([c["ncount"][t] for c in f.chunks])}
        b.update({n: np.array([c[n][t] for c in f.chunks]) for n in names})
        blocks.append(b)
    return blocks


def convert(outdir: str | Path, cfg: Config) -> Path:
    """LAMMPS output -> a chuteflow run directory, so ``chuteflow analyze DIR`` works on it:
    ``thermo.csv`` (flow phase), ``profiles.csv`` (one window per ``fix ave/chunk`` block:
    phi from the centre-counted mass density, v; no stress columns: NaN), ``setup.json``, and
    ``profile.csv`` (z from the base top, phi, vx over the last 30 % of the blocks) for
    ``chuteflow analyze --profile``."""
    from .measure import PROFILE_COLUMNS

    out = Path(outdir)
    tab = thermo_table(out / "log.lammps")
    n_flow = int(np.count_nonzero(np.loadtxt(out / "state.data", skiprows=11,
                                             max_rows=_natoms(out), usecols=1) == 1))  # fmt: skip
    rows = ["step,time,phase,ke,ke_rot,ke_per_grain"]
    for step, ke, kr in tab[:, :3].tolist():
        rows.append(f"{int(step)},{step * cfg.run.dt:.10g},flow,{ke!r},{kr!r},"
                    f"{(ke + kr) / max(n_flow, 1)!r}")  # fmt: skip
    atomic_write_text(out / "thermo.csv", "\n".join(rows) + "\n")
    base_top = float((out / "base_top.txt").read_text())
    atomic_write_text(out / "setup.json", json.dumps({"base_top": base_top, "engine": "lammps"}))
    blocks = read_ave_chunk(out / "profile.txt")
    span = cfg.output.sample_every * cfg.output.profile_window * cfg.run.dt
    lines = [",".join(PROFILE_COLUMNS)]
    for w, b in enumerate(blocks):
        t_end = b["step"] * cfg.run.dt
        cols = {c: np.full(b["Coord1"].size, np.nan) for c in PROFILE_COLUMNS}
        cols.update(window=np.full(b["Coord1"].size, w), t_start=t_end - span, t_end=t_end,
                    samples=cfg.output.profile_window, z=b["Coord1"],
                    phi=b["density/mass"] / RHO_S, rho=b["density/mass"], vx=b["vx"],
                    vz=b["vz"], vy=0.0)  # fmt: skip
        data = np.column_stack([np.broadcast_to(cols[c], b["Coord1"].shape)
                                for c in PROFILE_COLUMNS])  # fmt: skip
        lines += [",".join(f"{v:.10g}" for v in row) for row in data]
    atomic_write_text(out / "profiles.csv", "\n".join(lines) + "\n")
    use = blocks[int(0.7 * len(blocks)) :] or blocks[-1:]
    nb = min(len(b["Coord1"]) for b in use)
    z = use[0]["Coord1"][:nb] - base_top
    rho = np.mean([b["density/mass"][:nb] for b in use], axis=0)
    vx = np.mean([b["vx"][:nb] for b in use], axis=0)
    keep = z > 0
    body = "\n".join(f"{a:.8g},{b:.8g},{c:.8g}" for a, b, c in
                     zip(z[keep], rho[keep] / RHO_S, vx[keep], strict=True))  # fmt: skip
    atomic_write_text(out / "profile.csv", "z,phi,vx\n" + body + "\n")
    return out


def _natoms(out: Path) -> int:
    return _natoms_lines((out / "state.data").read_text().splitlines())


def run(cfg: Config, outdir: str | Path, ranks: int = 1) -> Path:
    """Export ``cfg``, run it under LAMMPS on ``ranks`` MPI ranks, convert the output."""
    out = export(cfg, outdir)
    run_lammps(out, "in.chute", ranks)
    return convert(out, cfg)


def read_data(path: str | Path, frozen_types: tuple[int, ...] = (2,),
              gravity: tuple[float, float, float] = (0.0, 0.0, -1.0),
              **contact: float) -> Simulation:  # fmt: skip
    """A chuteflow simulation from a LAMMPS data file (atom_style sphere, diameter 1).

    Atoms of ``frozen_types`` become the frozen base; x and y are periodic with the file's box
    (lower corner moved to 0), z is open. Velocities and angular velocities are read from the
    Velocities section if present. ``contact`` takes the names of ``Simulation.from_grains``.
    """
    lines = Path(path).read_text().splitlines()
    n = _natoms_lines(lines)
    lo, hi = {}, {}
    for ln in lines[:40]:
        parts = ln.split()
        if len(parts) >= 4 and parts[3] in ("xhi", "yhi", "zhi"):
            axis = parts[3][0]
            lo[axis], hi[axis] = float(parts[0]), float(parts[1])
    k = next(i for i, ln in enumerate(lines) if ln.strip().startswith("Atoms"))
    atoms = np.array([[float(v) for v in ln.split()[:7]] for ln in lines[k + 2 : k + 2 + n]])
    if atoms.shape != (n, 7):
        raise ValueError(f"{path}: expected {n} 'Atoms # sphere' rows of 7 columns")
    if not np.allclose(atoms[:, 2], 1.0):
        raise ValueError(f"{path}: chuteflow grains have diameter 1 (found {set(atoms[:, 2])})")
    order = np.argsort(atoms[:, 0])
    atoms = atoms[order]
    x = atoms[:, 4:7] - np.array([lo["x"], lo["y"], 0.0])
    v = np.zeros((n, 3))
    w = np.zeros((n, 3))
    kv = [i for i, ln in enumerate(lines) if ln.strip() == "Velocities"]
    if kv:
        vel = np.array([[float(t) for t in ln.split()[:7]]
                        for ln in lines[kv[0] + 2 : kv[0] + 2 + n]])  # fmt: skip
        vel = vel[np.argsort(vel[:, 0])]
        v, w = vel[:, 1:4], vel[:, 4:7]
    frozen = np.isin(atoms[:, 1].astype(int), frozen_types)
    box = (hi["x"] - lo["x"], hi["y"] - lo["y"])
    return Simulation.from_grains(x, v, w, frozen=frozen, box=box, gravity=gravity, **contact)


def _natoms_lines(lines: list[str]) -> int:
    for ln in lines[:10]:
        if ln.strip().endswith("atoms"):
            return int(ln.split()[0])
    raise ValueError("LAMMPS data file: no atom count")
