"""Samplers that run inside a simulation (SPEC §6): z-binned profiles and the stress of eq. 8.

``ProfileSampler.sample(sim)`` adds one snapshot to the running sums of the current window; every
``window`` samples the window is closed and its averaged profile appended to ``profiles.csv``
(one row per bin and window). All loops over grains and pairs are Numba kernels.

Binning (z from the bottom of the base, bins of width ``dz`` [d]):
- volume fraction phi: the exact sphere-slab intersection volume of each grain (not centre
  counting); mass and momentum are shared between bins in the same proportion;
- v (mass-weighted), granular temperature T = <m |v - vbar|^2> / (3 <m>) about the window's mean
  velocity of the bin, coordination number (touching partners per grain, by centre);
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

import numpy as np
from numba import njit, prange

from .engine import Simulation
from .engine.cpu import contact_ij
from .engine.space import min_image
from .model import interaction_range2_cpu

RHO_S = 6.0 / math.pi  # solid density [m / d^3] (SPEC §1)
R = 0.5

# Accumulator columns per bin.
MASS, MOM, KIN, CON, NCON, NCEN = 0, 1, 4, 10, 19, 20
NACC = 21
KIN_NAMES = ("xx", "yy", "zz", "xy", "xz", "yz")
KIN_IDX = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
KIN_IDX_ARR = np.array(KIN_IDX, dtype=np.int64)


def slab_volume(zc, a, b):
    """Volume [d^3] of the grain (radius R) at height zc between the planes z = a and z = b
    (plain: compiled here for the CPU and in ``measure_cuda`` for the GPU)."""
    u1 = max(a - zc, -R)
    u2 = min(b - zc, R)
    if u2 <= u1:
        return 0.0
    return math.pi * (R * R * (u2 - u1) - (u2 * u2 * u2 - u1 * u1 * u1) / 3.0)


_slab_volume = njit(cache=True, inline="always")(slab_volume)


def branch_share(lo, hi, b, dz, b0, b1):
    """Share of bin b (of the bins b0..b1 it crosses) in a branch vector from height lo to hi:
    the length inside the bin over the whole (method of planes; a flat branch goes whole to its
    bin). Plain: compiled here and in ``measure_cuda``."""
    if hi - lo < 1e-12:
        return 1.0 if b0 == b1 else 0.0
    return (min(hi, (b + 1) * dz) - max(lo, b * dz)) / (hi - lo)


_branch_share = njit(cache=True, inline="always")(branch_share)


@njit(parallel=True, cache=True, error_model="numpy")
def _grain_sums(x, v, frozen, dz, nbins, acc, nchunk):
    n = x.shape[0]
    part = np.zeros((nchunk, nbins, NACC))
    vsph = math.pi / 6.0
    for c in prange(nchunk):
        for i in range(c * n // nchunk, (c + 1) * n // nchunk):
            if frozen[i]:
                continue
            zc = x[i, 2]
            b0 = max(int(math.floor((zc - R) / dz)), 0)
            b1 = min(int(math.floor((zc + R) / dz)), nbins - 1)
            for b in range(b0, b1 + 1):
                frac = _slab_volume(zc, b * dz, (b + 1) * dz) / vsph
                if frac <= 0.0:
                    continue
                part[c, b, MASS] += frac
                for a in range(3):
                    part[c, b, MOM + a] += frac * v[i, a]
                for m in range(6):
                    p, q = KIN_IDX_ARR[m, 0], KIN_IDX_ARR[m, 1]
                    part[c, b, KIN + m] += frac * v[i, p] * v[i, q]
            bc = int(math.floor(zc / dz))
            if 0 <= bc < nbins:
                part[c, bc, NCEN] += 1.0
    for c in range(nchunk):
        for b in range(nbins):
            for m in range(NACC):
                acc[b, m] += part[c, b, m]


@njit(parallel=True, cache=True, error_model="numpy")
def _contact_sums(x, v, w, frozen, row_start, nbr, hist, Lbox, inv_L, params, dz, nbins, acc,
                  nchunk):  # fmt: skip
    A, rc = params[5], params[7]
    n = x.shape[0]
    part = np.zeros((nchunk, nbins, NACC))
    rcut2 = interaction_range2_cpu(A, rc)
    for c in prange(nchunk):
        for i in range(c * n // nchunk, (c + 1) * n // nchunk):
            for k in range(row_start[i], row_start[i + 1]):
                j = nbr[k]
                dx, dy, dz_ = min_image(x, i, j, Lbox, inv_L)
                rsq = dx * dx + dy * dy + dz_ * dz_
                if rsq >= rcut2:
                    continue
                # The contact law at the sampled state, the history held (dt = 0).
                res = contact_ij(i, j, k, dx, dy, dz_, v, w, frozen, hist, params, 0.0)
                fx, fy, fz = res[0], res[1], res[2]
                rr = (dx, dy, dz_)
                ff = (fx, fy, fz)
                # The branch vector runs from z_j to z_i = z_j + dz_; share it between bins.
                zi = x[i, 2]
                zj = zi - dz_
                lo = min(zi, zj)
                hi = max(zi, zj)
                if rsq < 1.0:  # touching: coordination by centre
                    for zz in (zi, zj):
                        bc = int(math.floor(zz / dz))
                        if 0 <= bc < nbins:
                            part[c, bc, NCON] += 1.0
                b0 = max(int(math.floor(lo / dz)), 0)
                b1 = min(int(math.floor(hi / dz)), nbins - 1)
                for b in range(b0, b1 + 1):
                    frac = _branch_share(lo, hi, b, dz, b0, b1)
                    if frac <= 0.0:
                        continue
                    for p in range(3):
                        for q in range(3):
                            part[c, b, CON + 3 * p + q] += frac * rr[p] * ff[q]
    for c in range(nchunk):
        for b in range(nbins):
            for m in range(NACC):
                acc[b, m] += part[c, b, m]


PROFILE_COLUMNS = (
    "window", "t_start", "t_end", "samples", "z", "phi", "rho", "vx", "vy", "vz", "T",
    "coordination", "sxx", "syy", "szz", "sxy", "sxz", "syz", "szx",
    "sxx_k", "szz_k", "sxz_k", "sxx_c", "szz_c", "sxz_c", "szx_c",
    "mx_t0", "mz_t0", "mx_t1", "mz_t1",
)  # fmt: skip
PROFILE_UNITS = {
    "window": "1", "t_start": "tau", "t_end": "tau", "samples": "1", "z": "d (bin centre)",
    "phi": "1", "rho": "m/d^3", "vx": "sqrt(g d)", "vy": "sqrt(g d)", "vz": "sqrt(g d)",
    "T": "g d", "coordination": "1", **{c: "m g/d^2" for c in PROFILE_COLUMNS[12:26]},
    **{c: "m sqrt(g d)/d^3" for c in PROFILE_COLUMNS[26:]},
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
        self._dacc = None  # device sums of the open window (GPU runs)
        self.m_first = np.zeros((self.nbins, 3))  # momentum per bin [m sqrt(g d)], 1st sample
        self.m_last = np.zeros((self.nbins, 3))

    def sample(self, sim: Simulation) -> None:
        """Add the current state of ``sim`` to the running window (on the GPU when the
        simulation runs there: only the window's sums come back)."""
        first = self.samples == 0
        last = self.samples + 1 >= self.window
        if first:
            self.t_start = sim.time
        eng = sim.device_engine
        if eng is not None:
            from .measure_cuda import add_profile_sums

            if first or last:  # this sample alone, for its momentum
                one = add_profile_sums(eng, self.dz, self.nbins).copy_to_host()
                self._keep_momentum(one, first, last)
                self.acc += one
            else:
                self._dacc = add_profile_sums(eng, self.dz, self.nbins, self._dacc)
        else:
            s = sim.s
            nchunk = 8
            one = np.zeros_like(self.acc)
            _grain_sums(s["x"], s["v"], s["frozen"], self.dz, self.nbins, one, nchunk)
            self._keep_momentum(one, first, last)
            self.acc += one
            _contact_sums(s["x"], s["v"], s["w"], s["frozen"], s["row_start"], s["nbr"],
                          s["hist"], sim._Lbox, sim._inv_L, sim._params, self.dz, self.nbins,
                          self.acc, nchunk)  # fmt: skip
        self.samples += 1
        if last:
            self._close(sim)

    def _keep_momentum(self, one: np.ndarray, first: bool, last: bool) -> None:
        if first:
            self.m_first[:] = one[:, MOM : MOM + 3]
        if last:
            self.m_last[:] = one[:, MOM : MOM + 3]

    def _flush(self) -> None:
        # Sums accumulated on the device join the host's.
        if self._dacc is not None:
            self.acc += self._dacc.copy_to_host()
            self._dacc = None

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
        self.acc[:] = state["prof_acc"]
        self.m_first[:] = state["prof_m_first"]
        self._dacc = None
        if self.path is not None and self.path.exists():
            # Keep only the windows closed before the checkpoint.
            lines = self.path.read_text().splitlines()
            keep = [lines[0]] + [ln for ln in lines[1:] if int(float(ln.split(",")[0]))
                                 < self.n_windows]  # fmt: skip
            self.path.write_text("\n".join(keep) + "\n")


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


# --- contact lifetimes (Fig. 8) --------------------------------------------------------------


def slab_contact(dx, dy, dz, zi, zlo, zhi, r2):
    """Whether a pair at separation (dx, dy, dz) = r_i - r_j, grain i at height zi, is a contact
    (closer than sqrt(r2)) with its midpoint in the slab zlo <= z <= zhi. Plain: compiled here
    and in ``measure_cuda``."""
    zm = zi - 0.5 * dz
    return dx * dx + dy * dy + dz * dz < r2 and zlo <= zm <= zhi


_slab_contact = njit(cache=True, inline="always")(slab_contact)


@njit(parallel=True, cache=True, error_model="numpy")
def _slab_contact_keys(x, tag, row_start, nbr, Lbox, inv_L, zlo, zhi, r2):
    """Keys tag_lo * N + tag_hi of the listed pairs closer than sqrt(r2) whose midpoint lies in
    zlo <= z <= zhi (unsorted)."""
    n = x.shape[0]
    counts = np.zeros(n, np.int64)
    for i in prange(n):
        k = 0
        for q in range(row_start[i], row_start[i + 1]):
            dx, dy, dz = min_image(x, i, nbr[q], Lbox, inv_L)
            if _slab_contact(dx, dy, dz, x[i, 2], zlo, zhi, r2):
                k += 1
        counts[i] = k
    start = np.zeros(n + 1, np.int64)
    for i in range(n):
        start[i + 1] = start[i] + counts[i]
    keys = np.empty(start[n], np.int64)
    for i in prange(n):
        k = start[i]
        for q in range(row_start[i], row_start[i + 1]):
            j = nbr[q]
            dx, dy, dz = min_image(x, i, j, Lbox, inv_L)
            if _slab_contact(dx, dy, dz, x[i, 2], zlo, zhi, r2):
                a, b = tag[i], tag[j]
                keys[k] = min(a, b) * n + max(a, b)
                k += 1
    return keys


class ContactLifetimes:
    """Durations of contacts in a slab (SPEC §6, the paper's Fig. 8).

    Two grains are in contact while their centres are within ``contact_range`` [d]; a contact
    counts for the slab while its midpoint is in ``zlo <= z <= zhi`` (z from the bottom of the
    base). Sampled every ``interval`` [tau]: a contact first seen at t1 and last seen at t2 lasted
    t2 - t1 + interval. Contacts already present at the first sample (unknown start) are left out;
    those still open at the end are kept apart as ``open_durations`` (lower bounds).
    """

    def __init__(self, zlo: float, zhi: float, interval: float,
                 contact_range: float = 1.01) -> None:  # fmt: skip
        if not zhi > zlo:
            raise ValueError(f"ContactLifetimes: need zhi > zlo, got {zlo}, {zhi}")
        self.zlo, self.zhi, self.interval = float(zlo), float(zhi), float(interval)
        self.r2 = float(contact_range) ** 2
        self.reset()

    def reset(self) -> None:
        """Forget every sample (the slab and interval stay)."""
        self.keys = np.zeros(0, np.int64)
        self.first = np.zeros(0)  # first seen [tau]; -inf when open at the first sample
        self.durations: list[np.ndarray] = []
        self.t_last = -math.inf
        self.samples = 0

    def sample(self, sim: Simulation) -> None:
        eng = sim.device_engine
        if eng is not None:  # keys found on the GPU
            from .measure_cuda import slab_contact_keys

            now = np.sort(slab_contact_keys(eng, self.zlo, self.zhi, self.r2))
        else:
            s = sim.s
            now = np.sort(_slab_contact_keys(s["x"], s["tag"], s["row_start"], s["nbr"],
                                             sim._Lbox, sim._inv_L, self.zlo, self.zhi,
                                             self.r2))  # fmt: skip
        t = sim.time
        if self.samples:
            ended = ~np.isin(self.keys, now, assume_unique=True)
            d = self.t_last - self.first[ended] + self.interval
            self.durations.append(d[np.isfinite(d)])
        keep = np.isin(self.keys, now, assume_unique=True)
        new = ~np.isin(now, self.keys, assume_unique=True)
        keys = np.concatenate([self.keys[keep], now[new]])
        start = t if self.samples else -math.inf  # unknown start for those open at the first
        first = np.concatenate([self.first[keep], np.full(int(new.sum()), start)])
        order = np.argsort(keys, kind="stable")
        self.keys, self.first = keys[order], first[order]
        self.t_last = t
        self.samples += 1

    @property
    def closed_durations(self) -> np.ndarray:
        """Durations of the contacts that began and ended while sampled [tau]."""
        return np.concatenate(self.durations) if self.durations else np.zeros(0)

    @property
    def open_durations(self) -> np.ndarray:
        """Lower bounds for the contacts still open at the last sample [tau]."""
        d = self.t_last - self.first + self.interval
        return d[np.isfinite(d)]

    def histogram(self, bin_width: float = 0.01, t_max: float | None = None):
        """Counts of closed durations in bins (0, w], (w, 2w], ... [tau]; returns (edges, n)."""
        d = self.closed_durations
        top = t_max if t_max is not None else max(float(d.max()) if d.size else bin_width,
                                                  bin_width)  # fmt: skip
        edges = np.arange(0.0, top + bin_width, bin_width)
        n, _ = np.histogram(d - 1e-12, bins=edges)
        return edges, n

    def state(self, prefix: str = "lt_") -> dict[str, np.ndarray]:
        st = {
            "keys": self.keys, "first": self.first, "durations": self.closed_durations,
            "zlo": np.float64(self.zlo), "zhi": np.float64(self.zhi),
            "interval": np.float64(self.interval), "r2": np.float64(self.r2),
            "t_last": np.float64(self.t_last), "samples": np.int64(self.samples),
        }  # fmt: skip
        return {prefix + k: v for k, v in st.items()}

    def restore(self, st: dict[str, np.ndarray], prefix: str = "lt_") -> None:
        def get(k: str) -> np.ndarray:
            return st[prefix + k]

        self.keys, self.first = get("keys").astype(np.int64), get("first").astype(float)
        self.durations = [get("durations")] if get("durations").size else []
        self.t_last, self.samples = float(get("t_last")), int(get("samples"))


class ContactClusters:
    """Connected clusters of long-lived contacts (the paper's outlook, beyond its Fig. 8).

    Tracks every contact of the bed (centres closer than ``contact_range`` [d]; 1.0: touching)
    at each sample, and every ``snapshot_every`` samples joins the flowing grains whose contact
    has lasted at least ``min_age`` [tau] into clusters (connected components). A contact open
    since before the first sample counts as long-lived once ``min_age`` has passed. ``rows``
    holds, per cluster of two or more grains: the snapshot time [tau], its size [grains] and
    its mean height [d from the bottom of the base]; ``snapshots`` and ``grains`` (the flowing
    grains) normalise them.
    """

    def __init__(self, interval: float, min_age: float = 0.3, snapshot_every: int = 100,
                 contact_range: float = 1.0) -> None:  # fmt: skip
        self.tracker = ContactLifetimes(0.0, 1e12, interval, contact_range)
        self.min_age, self.snapshot_every = float(min_age), int(snapshot_every)
        self.reset()

    def reset(self) -> None:
        """Forget every sample and cluster (the settings stay)."""
        self.tracker.reset()
        self.t_first = math.nan
        self.snapshots = 0
        self.grains = 0
        self.rows: list[tuple[float, int, float]] = []

    def sample(self, sim: Simulation) -> None:
        if self.tracker.samples == 0:
            self.t_first = sim.time
        self.tracker.sample(sim)
        if self.tracker.samples % self.snapshot_every == 0:
            self._snapshot(sim)

    def _snapshot(self, sim: Simulation) -> None:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        t, lt = sim.time, self.tracker
        if t - self.t_first < self.min_age - 1e-9:
            return
        age = t - lt.first + lt.interval  # inf for a contact open since the first sample
        n = sim.n
        a, b = np.divmod(lt.keys[age >= self.min_age - 1e-9], n)
        frozen = sim.frozen
        keep = ~frozen[a] & ~frozen[b]
        a, b = a[keep], b[keep]
        graph = coo_matrix((np.ones(a.size), (a, b)), shape=(n, n))
        _, label = connected_components(graph, directed=False)
        size = np.bincount(label, minlength=n)
        z = np.bincount(label, sim.positions[:, 2], minlength=n)
        roots = np.flatnonzero(size >= 2)
        self.rows += [(t, int(size[r]), float(z[r] / size[r])) for r in roots]
        self.snapshots += 1
        self.grains = int(np.count_nonzero(~frozen))

    def state(self) -> dict[str, np.ndarray]:
        return {**self.tracker.state("cl_"), "cl_rows": np.array(self.rows).reshape(-1, 3),
                "cl_t_first": np.float64(self.t_first), "cl_snapshots": np.int64(self.snapshots),
                "cl_grains": np.int64(self.grains)}  # fmt: skip

    def restore(self, st: dict[str, np.ndarray]) -> None:
        self.tracker.restore(st, "cl_")
        self.rows = [(float(t), int(s), float(z)) for t, s, z in st["cl_rows"]]
        self.t_first = float(st["cl_t_first"])
        self.snapshots, self.grains = int(st["cl_snapshots"]), int(st["cl_grains"])

    def write(self, path: Path) -> None:
        from .files import atomic_write_text

        atomic_write_text(
            path,
            "# clusters of flowing grains joined by contacts (centres closer than range [d]) "
            f"that lasted at least min_age [tau]; range={math.sqrt(self.tracker.r2):.6g} "
            f"min_age={self.min_age:g} snapshots={self.snapshots} grains={self.grains}\n"
            "time,size,z\n" + "".join(f"{t:.6g},{s},{z:.4f}\n" for t, s, z in self.rows),
        )
