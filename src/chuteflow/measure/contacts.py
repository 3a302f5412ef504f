"""Contacts sampled during a run (SPEC §6): their lifetimes in a slab (the paper's Fig. 8) and
the clusters that long-lived contacts join (beyond the paper). The slab's contacts are found in
the simulation's backend; only their keys come to the host."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from ..constants import LIFETIME_RANGE
from ..files import write_csv

if TYPE_CHECKING:
    from ..engine import Simulation


@njit(cache=True, inline="always")
def _unit_normal(rij, k, out, q):
    # Separation k's unit normal into out[q], pointing up: from the lower grain's centre to
    # the upper's (along +x where level), so that it does not depend on which grain the list
    # names first.
    dx, dy, dz = rij[k, 0], rij[k, 1], rij[k, 2]
    up = -1.0 if dz < 0 or (dz == 0 and dx < 0) else 1.0
    s = up / np.sqrt(dx * dx + dy * dy + dz * dz)
    out[q, 0], out[q, 1], out[q, 2] = dx * s, dy * s, dz * s


@njit(cache=True)
def _merge(keys, first, zfirst, nfirst, now, znow, rij, by_key, t_new):
    """One sample's contacts (keys ``now``, unique, ``now[by_key]`` sorted) against the tracked ones
    (``keys``, sorted and unique, with when and where each was first seen and its normal then):
    the new tracked arrays in key order (a contact not tracked before gets ``t_new``, its height
    and normal now) and the indices of the tracked contacts that ended, in key order."""
    m, held = now.shape[0], keys.shape[0]
    keys_new = np.empty(m, np.int64)
    first_new = np.empty(m)
    z_new = np.empty(m)
    nfirst_new = np.empty((m, 3))
    nlast = np.empty((m, 3))
    ended = np.empty(held, np.int64)
    n_ended = 0
    p = 0
    for q in range(m):
        k = by_key[q]
        key = now[k]
        keys_new[q] = key
        _unit_normal(rij, k, nlast, q)
        while p < held and keys[p] < key:
            ended[n_ended] = p
            n_ended += 1
            p += 1
        if p < held and keys[p] == key:
            first_new[q], z_new[q] = first[p], zfirst[p]
            nfirst_new[q, 0], nfirst_new[q, 1], nfirst_new[q, 2] = (
                nfirst[p, 0], nfirst[p, 1], nfirst[p, 2])  # fmt: skip
            p += 1
        else:
            first_new[q], z_new[q] = t_new, znow[k]
            nfirst_new[q, 0], nfirst_new[q, 1], nfirst_new[q, 2] = (
                nlast[q, 0], nlast[q, 1], nlast[q, 2])  # fmt: skip
    while p < held:
        ended[n_ended] = p
        n_ended += 1
        p += 1
    return keys_new, first_new, z_new, nfirst_new, nlast, ended[:n_ended]


Scan = tuple[np.ndarray, np.ndarray, np.ndarray]  # keys, midpoints' heights, separations


def picked(scan: Scan, zlo: float, zhi: float, r2: float) -> Scan:
    """The contacts of a wider ``slab_contacts`` scan that the backend would find for this slab
    and range: its own test (``measure.deposits.slab_contact``), term for term."""
    keys, zmid, rij = scan
    dx, dy, dz = rij[:, 0], rij[:, 1], rij[:, 2]
    mine = (dx * dx + dy * dy + dz * dz < r2) & (zlo <= zmid) & (zmid <= zhi)
    return keys[mine], zmid[mine], rij[mine]


class ContactLifetimes:
    """Durations of contacts in a slab (SPEC §6, the paper's Fig. 8).

    Two grains are in contact while their centres are within ``contact_range`` [d]; a contact
    counts for the slab while its midpoint is in ``zlo <= z <= zhi`` (z from the bottom of the
    base). Sampled every ``interval`` [tau]: a contact first seen at t1 and last seen at t2 lasted
    t2 - t1 + interval. Contacts already present at the first sample (unknown start) are left out;
    those still open at the end are kept apart as ``open_durations`` (lower bounds: censored).
    ``closed_starts`` and ``open_starts`` [tau] are when each was first seen, for errors from
    blocks in time (:class:`chuteflow.analysis.ContactSurvival`); ``closed_heights`` and
    ``open_heights`` [d from the bottom of the base] where its midpoint was then, for lifetimes
    by height (:class:`chuteflow.analysis.SurvivalByHeight`); ``closed_births`` and
    ``closed_deaths`` (and ``open_births``, ``open_deaths``) the unit normal (pointing up) when
    first and last seen, and ``closed_pairs`` (``open_pairs``) which pair it was, for how
    contacts form and break in the shear (:class:`chuteflow.analysis.ContactOrientation`).
    """

    def __init__(self, zlo: float, zhi: float, interval: float,
                 contact_range: float = LIFETIME_RANGE) -> None:  # fmt: skip
        if not zhi > zlo:
            raise ValueError(f"ContactLifetimes: need zhi > zlo, got {zlo}, {zhi}")
        self.zlo, self.zhi, self.interval = float(zlo), float(zhi), float(interval)
        self.r2 = float(contact_range) ** 2
        self.reset()

    def reset(self) -> None:
        """Forget every sample (the slab and interval stay)."""
        self.keys = np.zeros(0, np.int64)
        self.first = np.zeros(0)  # first seen [tau]; -inf when open at the first sample
        self.zfirst = np.zeros(0)  # the midpoint's height when first seen [d]
        self.nfirst = np.zeros((0, 3))  # the unit normal when first seen
        self.nlast = np.zeros((0, 3))  # and when last seen
        self.durations: list[np.ndarray] = []
        self.starts: list[np.ndarray] = []
        self.heights: list[np.ndarray] = []
        self.births: list[np.ndarray] = []
        self.deaths: list[np.ndarray] = []
        self.pairs: list[np.ndarray] = []
        self.t_last = -math.inf
        self.samples = 0

    def sample(self, sim: Simulation, scan: Scan | None = None) -> None:
        """Add the contacts of the slab now, found in the simulation's backend; or picked from
        ``scan``, the backend's ``slab_contacts`` over a slab and range that hold this one's
        (one pass over the list for several trackers)."""
        found = (sim.backend.slab_contacts(self.zlo, self.zhi, self.r2) if scan is None
                 else picked(scan, self.zlo, self.zhi, self.r2))  # fmt: skip
        self.add(sim.time, *found)

    def add(self, t: float, now: np.ndarray, znow: np.ndarray, rij: np.ndarray) -> None:
        """Add one sample at time ``t`` [tau]: the contacts' keys, their midpoints' heights [d]
        and separations (M, 3) [d], in any order."""
        # The merge is compiled (it is a probe's main cost; in NumPy it took four times as
        # long), the sort NumPy's (five times faster than Numba's). The keys are unique: no
        # order among equals to keep. The first sample's contacts have an unknown start.
        now = np.ascontiguousarray(now, np.int64)
        keys, first, zfirst, nfirst, nlast, ended = _merge(
            self.keys, self.first, self.zfirst, self.nfirst, now,
            np.ascontiguousarray(znow, np.float64),
            np.ascontiguousarray(rij, np.float64).reshape(-1, 3), np.argsort(now),
            t if self.samples else -math.inf)  # fmt: skip
        if self.samples:
            d = self.t_last - self.first[ended] + self.interval
            known = np.isfinite(d)
            seen = ended[known]
            self.durations.append(d[known])
            self.starts.append(self.first[seen])
            self.heights.append(self.zfirst[seen])
            self.births.append(self.nfirst[seen])
            self.deaths.append(self.nlast[seen])
            self.pairs.append(self.keys[seen])
        self.keys, self.first, self.zfirst = keys, first, zfirst
        self.nfirst, self.nlast = nfirst, nlast
        self.t_last = t
        self.samples += 1

    @property
    def closed_durations(self) -> np.ndarray:
        """Durations of the contacts that began and ended while sampled [tau]."""
        return np.concatenate(self.durations) if self.durations else np.zeros(0)

    @property
    def closed_starts(self) -> np.ndarray:
        """When each closed contact was first seen [tau] (NaN where a checkpoint written
        before starts were kept held it)."""
        return np.concatenate(self.starts) if self.starts else np.zeros(0)

    @property
    def closed_heights(self) -> np.ndarray:
        """Where each closed contact's midpoint was when first seen [d from the bottom of the
        base] (NaN where a checkpoint written before heights were kept held it)."""
        return np.concatenate(self.heights) if self.heights else np.zeros(0)

    @property
    def closed_births(self) -> np.ndarray:
        """Each closed contact's unit normal when first seen (M, 3), pointing up (NaN where a
        checkpoint written before normals were kept held it)."""
        return np.concatenate(self.births) if self.births else np.zeros((0, 3))

    @property
    def closed_deaths(self) -> np.ndarray:
        """Each closed contact's unit normal when last seen (M, 3), pointing up."""
        return np.concatenate(self.deaths) if self.deaths else np.zeros((0, 3))

    @property
    def closed_pairs(self) -> np.ndarray:
        """Each closed contact's pair, tag_lo * N + tag_hi (-1 where a checkpoint written before
        pairs were kept held it)."""
        return np.concatenate(self.pairs) if self.pairs else np.zeros(0, np.int64)

    @property
    def open_pairs(self) -> np.ndarray:
        """The pair of each contact still open at the last sample."""
        return self.keys[np.isfinite(self.first)]

    @property
    def open_durations(self) -> np.ndarray:
        """Lower bounds for the contacts still open at the last sample [tau]."""
        d = self.t_last - self.first + self.interval
        return d[np.isfinite(d)]

    @property
    def open_starts(self) -> np.ndarray:
        """When each contact still open at the last sample was first seen [tau]."""
        return self.first[np.isfinite(self.first)]

    @property
    def open_heights(self) -> np.ndarray:
        """Where each contact still open at the last sample had its midpoint when first seen
        [d from the bottom of the base]."""
        return self.zfirst[np.isfinite(self.first)]

    @property
    def open_births(self) -> np.ndarray:
        """The unit normal, pointing up, of each contact still open at the last sample when
        first seen (M, 3)."""
        return self.nfirst[np.isfinite(self.first)]

    @property
    def open_deaths(self) -> np.ndarray:
        """And at the last sample (M, 3): not its death, which is still to come."""
        return self.nlast[np.isfinite(self.first)]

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
            "keys": self.keys, "first": self.first, "zfirst": self.zfirst,
            "durations": self.closed_durations, "starts": self.closed_starts,
            "heights": self.closed_heights, "nfirst": self.nfirst, "nlast": self.nlast,
            "births": self.closed_births, "deaths": self.closed_deaths,
            "pairs": self.closed_pairs,
            "zlo": np.float64(self.zlo), "zhi": np.float64(self.zhi),
            "interval": np.float64(self.interval), "r2": np.float64(self.r2),
            "t_last": np.float64(self.t_last), "samples": np.int64(self.samples),
        }  # fmt: skip
        return {prefix + k: v for k, v in st.items()}

    def restore(self, st: dict[str, np.ndarray], prefix: str = "lt_") -> None:
        def get(k: str) -> np.ndarray:
            return st[prefix + k]

        def kept(k: str, *shape: int) -> np.ndarray:
            # A checkpoint from before this was kept: unknown (NaN), one per contact.
            return st[prefix + k].astype(float) if prefix + k in st else np.full(shape, np.nan)

        self.keys, self.first = get("keys").astype(np.int64), get("first").astype(float)
        m = self.keys.size
        self.zfirst = kept("zfirst", m)
        self.nfirst, self.nlast = kept("nfirst", m, 3), kept("nlast", m, 3)
        d = get("durations")
        self.durations = [d] if d.size else []
        self.starts = [kept("starts", d.size)] if d.size else []
        self.heights = [kept("heights", d.size)] if d.size else []
        self.births = [kept("births", d.size, 3)] if d.size else []
        self.deaths = [kept("deaths", d.size, 3)] if d.size else []
        pairs = st[prefix + "pairs"] if prefix + "pairs" in st else np.full(d.size, -1)
        self.pairs = [np.asarray(pairs, np.int64)] if d.size else []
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
        self.tracker = ContactLifetimes(-math.inf, math.inf, interval, contact_range)
        self.min_age, self.snapshot_every = float(min_age), int(snapshot_every)
        self.reset()

    def reset(self) -> None:
        """Forget every sample and cluster (the settings stay)."""
        self.tracker.reset()
        self.t_first = math.nan
        self.snapshots = 0
        self.grains = 0
        self.rows: list[tuple[float, int, float]] = []

    @property
    def r2(self) -> float:
        """The squared contact range [d^2]."""
        return self.tracker.r2

    def sample(self, sim: Simulation, scan: Scan | None = None) -> None:
        """Add the bed's contacts now (``scan``: as :meth:`ContactLifetimes.sample`)."""
        if self.tracker.samples == 0:
            self.t_first = sim.time
        self.tracker.sample(sim, scan)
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
        """``contact_clusters.csv``: time [tau], size [grains], z [d] per cluster."""
        write_csv(
            path, rows=[{"time": t, "size": n, "z": z} for t, n, z in self.rows],
            names=("time", "size", "z"), fmt={"time": ".6g", "z": ".4f"},
            comment="clusters of flowing grains joined by contacts (centres closer than range "
            f"[d]) that lasted at least min_age [tau]; range={math.sqrt(self.tracker.r2):.6g} "
            f"min_age={self.min_age:g} snapshots={self.snapshots} grains={self.grains}",
        )
