"""Samplers that run inside a simulation (SPEC §6): z-binned profiles and the stress of eq. 8.

``ProfileSampler.sample(sim)`` adds one snapshot to the running sums of the current window; every
``window`` samples the window is closed and its averaged profile appended to ``profiles.csv``
(one row per bin and window). What each grain and pair adds is ``measure.deposits``; the loops
over them are the simulation's backend's.

Binning (z from the bottom of the base, bins of width ``dz`` [d]):
- volume fraction phi: the exact sphere-slab intersection volume of each grain (not centre
  counting); mass and momentum are shared between bins in the same proportion;
- v (mass-weighted), granular temperature T = <m |v - vbar|^2> / (3 <m>) about the window's mean
  velocity of the bin, coordination number (touching partners per grain, by centre);
- the touching contacts' fabric, by the bin of a contact's midpoint: their number per volume
  ``fabric_n`` and the sums of n^a n^b of their unit normals per volume (``fabric_xx``,
  ``fabric_zz``, ``fabric_xz``), so that <n^a n^b> = fabric_ab / fabric_n over any span of
  windows (``analysis.FabricProfile``);
- stress, eq. 8, in its own sign convention (compression positive):
  sigma_ab = (1/V) [sum_pairs r_ij^a F_ij^b + sum_i m (v_i^a - vbar^a)(v_i^b - vbar^b)],
  F_ij = F_n + F_t + F^c the force on i from j, r_ij = r_i - r_j. Each pair's term is shared
  between the bins its branch vector crosses, in proportion to the length inside each bin (the
  method of planes), so that the steady momentum balance holds:
  sigma_zz(z) = g cos(theta) int_z^top rho dz' and sigma_xz(z) = -g sin(theta) int_z^top rho dz'
  (the shear stress tau = -sigma_xz is positive down the slope).
The contact force is the contact law at the sampled state with the history held (dt = 0).

Each window also keeps the instantaneous momentum density (rho v_x, rho v_z per bin) of its first
and last samples (``mx_t0, mz_t0, mx_t1, mz_t1``): the mean stress of a span of windows obeys the
momentum balance with the inertia (P(t_last) - P(t_first)) / (t_last - t_first) exactly up to
sampling noise, where a trend fitted to window means cannot follow a bed that breathes (its
vertical momentum swings by ~0.04 N sqrt(g d) within a fraction of tau in a freshly failed bed).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..constants import RHO_S
from .deposits import CON, FAB, GAP, KIN, KIN_IDX, KIN_NAMES, MASS, MOM, NACC, NCEN, NCON, NOR

if TYPE_CHECKING:
    from ..engine import Simulation


PROFILE_COLUMNS = (
    "window", "t_start", "t_end", "samples", "z", "phi", "rho", "vx", "vy", "vz", "T",
    "coordination", "sxx", "syy", "szz", "sxy", "sxz", "syz", "szx",
    "sxx_k", "szz_k", "sxz_k", "sxx_c", "szz_c", "sxz_c", "szx_c",
    "sxx_n", "szz_n", "sxz_n", "sxx_g", "szz_g", "sxz_g",
    "mx_t0", "mz_t0", "mx_t1", "mz_t1", "fabric_n", "fabric_xx", "fabric_zz", "fabric_xz",
)  # fmt: skip
#: The touching contacts' fabric (per d^3, by midpoint), in the order of the deposits' FAB.
FABRIC_COLUMNS = PROFILE_COLUMNS[-4:]
#: Columns a profiles.csv written before them lacks (NaN when such a run is resumed).
NEWER_COLUMNS = ("sxx_n", "szz_n", "sxz_n", "sxx_g", "szz_g", "sxz_g", *FABRIC_COLUMNS)
PROFILE_UNITS = {
    "window": "1", "t_start": "tau", "t_end": "tau", "samples": "1", "z": "d (bin centre)",
    "phi": "1", "rho": "m/d^3", "vx": "sqrt(g d)", "vy": "sqrt(g d)", "vz": "sqrt(g d)",
    "T": "g d", "coordination": "1", **{c: "m g/d^2" for c in PROFILE_COLUMNS[12:32]},
    **{c: "m sqrt(g d)/d^3" for c in PROFILE_COLUMNS[32:36]},
    **{c: "1/d^3" for c in FABRIC_COLUMNS},
}  # fmt: skip


def profile_table(acc: np.ndarray, samples: int, area: float, dz: float) -> dict[str, np.ndarray]:
    """Averaged profiles of one window from its sums (mass in m; see the module docstring)."""
    nb = acc.shape[0]
    s = max(samples, 1)
    vol = area * dz
    mass = acc[:, MASS] / s
    with np.errstate(invalid="ignore", divide="ignore"):
        vbar = np.where(mass[:, None] > 0, acc[:, MOM : MOM + 3] / s / mass[:, None], 0.0)
        kin = {}
        for m, (p, q) in enumerate(KIN_IDX):
            kin[KIN_NAMES[m]] = (acc[:, KIN + m] / s - mass * vbar[:, p] * vbar[:, q]) / vol
        con = {
            a + b: acc[:, CON + 3 * p + q] / s / vol
            for p, a in enumerate("xyz")
            for q, b in enumerate("xyz")
        }
        normal = {c: acc[:, NOR + m] / s / vol for m, c in enumerate(("xx", "zz", "xz"))}
        gap = {c: acc[:, GAP + m] / s / vol for m, c in enumerate(("xx", "zz", "xz"))}
        T = np.where(mass > 0, (kin["xx"] + kin["yy"] + kin["zz"]) * vol / (3 * mass), 0.0)
        ncen = acc[:, NCEN] / s
        coord = np.where(ncen > 0, acc[:, NCON] / s / np.maximum(ncen, 1e-300), 0.0)
    phi = mass / RHO_S / vol
    out = {
        "z": (np.arange(nb) + 0.5) * dz, "phi": phi, "rho": phi * RHO_S,
        "vx": vbar[:, 0], "vy": vbar[:, 1], "vz": vbar[:, 2], "T": T, "coordination": coord,
        "sxx": kin["xx"] + con["xx"], "syy": kin["yy"] + con["yy"], "szz": kin["zz"] + con["zz"],
        "sxy": kin["xy"] + con["xy"], "sxz": kin["xz"] + con["xz"], "syz": kin["yz"] + con["yz"],
        "szx": kin["xz"] + con["zx"],
        "sxx_k": kin["xx"], "szz_k": kin["zz"], "sxz_k": kin["xz"],
        "sxx_c": con["xx"], "szz_c": con["zz"], "sxz_c": con["xz"], "szx_c": con["zx"],
        **{f"s{c}_n": normal[c] for c in normal}, **{f"s{c}_g": gap[c] for c in gap},
        **{c: acc[:, FAB + m] / s / vol for m, c in enumerate(FABRIC_COLUMNS)},
    }  # fmt: skip
    return out


class ProfileSampler:
    """z-binned, time-averaged profiles and stress (SPEC §6), in windows of ``window`` samples.

    Parameters: ``zmax`` top of the binned range [d]; ``dz`` bin width [d]; ``window`` samples per
    averaged profile; ``path`` the CSV the windows are appended to (None: kept in memory only).
    """

    def __init__(self, zmax: float, dz: float = 1.0, window: int = 100,
                 path: str | Path | None = None) -> None:  # fmt: skip
        if dz <= 0 or zmax <= dz:
            raise ValueError(f"ProfileSampler: need 0 < dz < zmax, got dz={dz}, zmax={zmax}")
        self.dz = float(dz)
        self.nbins = int(math.ceil(zmax / dz))
        self.window = int(window)
        self.path = None if path is None else Path(path)
        self.acc = np.zeros((self.nbins, NACC))
        self.samples = 0
        self.t_start = math.nan
        self.n_windows = 0
        self.windows: list[dict[str, np.ndarray]] = []
        self._sums = None  # the backend's sums of the open window (made at its first sample)
        self._backend = None
        self.m_first = np.zeros((self.nbins, 3))  # momentum per bin [m sqrt(g d)], 1st sample
        self.m_last = np.zeros((self.nbins, 3))

    def sample(self, sim: Simulation) -> None:
        """Add the current state of ``sim`` to the running window, in the simulation's
        backend (on a GPU only the window's sums come back, when it closes)."""
        first = self.samples == 0
        last = self.samples + 1 >= self.window
        if first:
            self.t_start = sim.time
        be = self._backend = sim.backend
        if self._sums is None:
            self._sums = be.new_sums(self.nbins, self.acc)
        momentum = ((self.m_first,) if first else ()) + ((self.m_last,) if last else ())
        be.add_profile_sums(self._sums, self.dz, self.nbins, momentum)
        self.samples += 1
        if last:
            self._close(sim)

    def _flush(self) -> None:
        # The backend's sums of the open window into ``acc``, their host copy.
        if self._sums is not None:
            self.acc[:] = self._backend.read_sums(self._sums)

    def _close(self, sim: Simulation) -> None:
        self._flush()
        area = float(sim.box[0] * sim.box[1])
        tab = profile_table(self.acc, self.samples, area, self.dz)
        nb = self.nbins
        row = {
            "window": np.full(nb, self.n_windows), "t_start": np.full(nb, self.t_start),
            "t_end": np.full(nb, sim.time), "samples": np.full(nb, self.samples), **tab,
        }  # fmt: skip
        vol = area * self.dz
        for name, m in (("t0", self.m_first), ("t1", self.m_last)):
            row[f"mx_{name}"] = m[:, 0] / vol
            row[f"mz_{name}"] = m[:, 2] / vol
        self.windows.append(row)
        if self.path is not None:
            self._append(row)
        self.n_windows += 1
        self.acc[:] = 0.0
        self._sums = None
        self.samples = 0

    def _append(self, row: dict[str, np.ndarray]) -> None:
        assert self.path is not None
        new = not self.path.exists()
        data = np.column_stack([row[c] for c in PROFILE_COLUMNS])
        with open(self.path, "a") as fh:
            if new:
                fh.write(",".join(PROFILE_COLUMNS) + "\n")
            np.savetxt(fh, data, delimiter=",", fmt="%.10g")
            fh.flush()

    # Checkpointing: the partial window travels with the simulation's checkpoint.
    def state(self) -> dict[str, np.ndarray]:
        self._flush()
        return {
            "prof_acc": self.acc.copy(), "prof_m_first": self.m_first.copy(),
            "prof_samples": np.int64(self.samples), "prof_t_start": np.float64(self.t_start),
            "prof_n_windows": np.int64(self.n_windows), "prof_dz": np.float64(self.dz),
            "prof_nbins": np.int64(self.nbins), "prof_window": np.int64(self.window),
        }  # fmt: skip

    def restore(self, state: dict[str, np.ndarray]) -> None:
        self.samples, self.t_start = int(state["prof_samples"]), float(state["prof_t_start"])
        self.n_windows = int(state["prof_n_windows"])
        acc = np.asarray(state["prof_acc"])
        self.acc[:] = math.nan  # a checkpoint from before the later columns: unknown there
        self.acc[:, : acc.shape[1]] = acc
        self.m_first[:] = state["prof_m_first"]
        self._sums = None
        if self.path is not None and self.path.exists():
            # Keep only the windows closed before the checkpoint, under today's header (a file
            # from before the later columns gets them as NaN).
            lines = self.path.read_text().splitlines()
            names = lines[0].split(",")
            keep = [ln.split(",") for ln in lines[1:]
                    if int(float(ln.split(",")[0])) < self.n_windows]  # fmt: skip
            cols = [names.index(c) if c in names else None for c in PROFILE_COLUMNS]
            rows = [",".join(r[k] if k is not None else "nan" for k in cols) for r in keep]
            self.path.write_text("\n".join([",".join(PROFILE_COLUMNS), *rows]) + "\n")


def read_profiles(path: str | Path) -> dict[str, np.ndarray]:
    """``profiles.csv`` as arrays keyed by column.

    Safe on the file of a run still going: a line the sampler is still writing (no newline yet,
    or too few fields) and a last window with fewer bins than the first are left out."""
    text = Path(path).read_text()
    lines = text.split("\n")
    names = lines[0].strip().split(",")
    body = lines[1:-1]  # the last piece is "" after a final newline, else a line in the writing
    body = [ln for ln in body if ln.count(",") == len(names) - 1]
    if not body:
        raise ValueError(f"{path}: no complete profile window yet")
    data = np.loadtxt(body, delimiter=",", ndmin=2)
    out = {name: data[:, k] for k, name in enumerate(names)}
    # The window in the writing: the last one short of the bins every earlier window has.
    wins, counts = np.unique(out["window"], return_counts=True)
    if wins.size > 1 and np.all(counts[:-1] == counts[0]) and counts[-1] < counts[0]:
        keep = out["window"] != wins[-1]
        out = {k: v[keep] for k, v in out.items()}
    return out
