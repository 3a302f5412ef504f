"""Files: LAMMPS text dumps (OVITO and ParaView open them), the thermo series, atomic writes."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from .engine import Simulation
from .files import atomic_write_text

__all__ = ["atomic_write_text", "dump_text", "read_dump", "read_thermo", "write_dump"]

DUMP_COLUMNS = "id type x y z ix iy iz vx vy vz omegax omegay omegaz fx fy fz radius"

THERMO_FIELDS = (
    "step", "time", "phase", "ke", "ke_rot", "ke_per_grain", "vx_mean", "contacts",
    "gx", "gz",
)  # fmt: skip
THERMO_UNITS = {
    "step": "1", "time": "tau", "phase": "settle|flow", "ke": "m g d", "ke_rot": "m g d",
    "ke_per_grain": "m g d", "vx_mean": "sqrt(g d)", "contacts": "1", "gx": "g", "gz": "g",
}  # fmt: skip


def dump_text(sim: Simulation) -> str:
    """The current state as a LAMMPS text dump: type 1 flowing, type 2 frozen base."""
    x = sim.positions
    img = sim.image_flags
    n = x.shape[0]
    typ = np.where(sim.frozen, 2, 1)
    zlo = float(min(x[:, 2].min() - 0.5, 0.0))
    zhi = float(x[:, 2].max() + 0.5)
    head = (
        f"ITEM: TIMESTEP\n{sim.step}\nITEM: NUMBER OF ATOMS\n{n}\n"
        f"ITEM: BOX BOUNDS {'pp' if sim.periodic[0] else 'ff'} "
        f"{'pp' if sim.periodic[1] else 'ff'} fm\n"
        f"0 {sim.box[0]:.10g}\n0 {sim.box[1]:.10g}\n{zlo:.10g} {zhi:.10g}\n"
        f"ITEM: ATOMS {DUMP_COLUMNS}\n"
    )
    cols = np.column_stack([
        np.arange(1, n + 1), typ, x, img, sim.velocities, sim.angular_velocities, sim.forces,
        np.full(n, 0.5),
    ])  # fmt: skip
    buf = io.StringIO()
    fmt = ["%d", "%d"] + ["%.10g"] * 3 + ["%d"] * 3 + ["%.10g"] * 9 + ["%.1f"]
    np.savetxt(buf, cols, fmt=fmt)
    return head + buf.getvalue()


def write_dump(sim: Simulation, path: str | Path) -> None:
    atomic_write_text(path, dump_text(sim))


def dump_files(run_dir: str | Path) -> list[Path]:
    """A run's snapshots, ``dumps/dump.<step>.lammpstrj`` as ``operations.Dump`` (and LAMMPS)
    write them, oldest first."""
    found = Path(run_dir).glob("dumps/dump.*.lammpstrj")
    return sorted(found, key=lambda f: int(f.name.split(".")[1]))


def read_dump(path: str | Path) -> dict[str, np.ndarray | int]:
    """Read a single-frame LAMMPS text dump into arrays keyed by column name (and 'step')."""
    lines = Path(path).read_text().splitlines()
    step = int(lines[lines.index("ITEM: TIMESTEP") + 1])
    k = next(i for i, s in enumerate(lines) if s.startswith("ITEM: ATOMS"))
    names = lines[k].split()[2:]
    data = np.loadtxt(lines[k + 1 :], ndmin=2)
    out: dict[str, np.ndarray | int] = {name: data[:, c] for c, name in enumerate(names)}
    out["step"] = step
    return out


def thermo_row(sim: Simulation, phase: str) -> dict[str, object]:
    ke, ke_rot = sim.kinetic_energy()
    mob = ~sim.grains.frozen
    n_mob = max(int(np.count_nonzero(mob)), 1)
    return {
        "step": sim.step,
        "time": round(sim.time, 10),
        "phase": phase,
        "ke": ke,
        "ke_rot": ke_rot,
        "ke_per_grain": (ke + ke_rot) / n_mob,
        "vx_mean": float(sim.grains.v[mob, 0].mean()) if mob.any() else 0.0,
        "contacts": sim.contact_count(),
        "gx": float(sim.gravity[0]),
        "gz": float(sim.gravity[2]),
    }


class ThermoWriter:
    """The kinetic-energy series, ``thermo.csv``, one row per ``output.thermo_every`` steps.

    Rows are appended and flushed as they come; on resume the file is cut back to the
    checkpoint's step so an interrupted and resumed run writes the same series.
    """

    def __init__(self, path: str | Path, resume_step: int | None = None) -> None:
        self.path = Path(path)
        if resume_step is not None and self.path.exists():
            with open(self.path, newline="") as fh:
                rows = [r for r in csv.DictReader(fh) if int(r["step"]) <= resume_step]
            self._fh = open(self.path, "w", newline="")
            self._w = csv.DictWriter(self._fh, THERMO_FIELDS)
            self._w.writeheader()
            self._w.writerows(rows)
        else:
            self._fh = open(self.path, "w", newline="")
            self._w = csv.DictWriter(self._fh, THERMO_FIELDS)
            self._w.writeheader()
        self._fh.flush()

    def write(self, row: dict[str, object]) -> None:
        self._w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def read_segments(path: str | Path) -> list[dict[str, str]]:
    """The rows of a run's ``segments.csv`` (:class:`.operations.SegmentLog`) as written,
    oldest first; none where the file is missing. ``path``: the file or its run directory."""
    path = Path(path)
    if path.is_dir():
        path = path / "segments.csv"
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def read_thermo(path: str | Path) -> dict[str, np.ndarray]:
    """The thermo series as arrays (the ``phase`` column as strings); the columns the file has
    (a converted LAMMPS series has step, time, phase and the energies)."""
    text = Path(path).read_text()
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # a run still writing: its last line is not done
    reader = csv.DictReader(io.StringIO(text))
    fields = reader.fieldnames or []
    rows = [r for r in reader if None not in r.values() and "" not in r.values()]
    out: dict[str, np.ndarray] = {}
    for k in fields:
        vals = [r[k] for r in rows]
        out[k] = np.array(vals) if k == "phase" else np.array(vals, dtype=float)
    return out
