"""GPU loop skeletons (numba-cuda) for the same model: the contact law is ``model.pair_force``
compiled with ``cuda.jit(device=True)``; only the loops differ from ``cpu.py``.

One thread per grain computes its half-list row (force and torque per pair into ``pf``/``pt``,
the history in place); a second kernel gathers each grain's pairs, its own row (+) and the pairs
where it is second (-, through a transposed index) in a fixed order, and kicks and drifts it: no
atomics on forces, so results do not depend on scheduling. A grain that moved more than half the
skin sets a flag; the neighbour list is then rebuilt on the GPU (:class:`DeviceList`) with the
same rules as ``neighbor.py``, so the renumbering, the list and the carried histories are those
of the CPU rebuild, entry for entry.

A step's two kernels take packed arrays (``grain``, ``pair``, ``cst``: 15 array arguments a
step where there were 26) and are queued a batch at a time, the host reading one number back
per batch; the rebuild takes its buffers from a grow-only pool.

Runs under numba's CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``) for tests without a GPU.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import cuda

from ..measure import deposits
from ..measure.deposits import MOM, NACC
from ..model import (
    P_A,
    P_DT,
    P_RC,
    exp_neg,
    interaction_range2,
    make_cohesive_force,
    make_contact_force,
    make_contact_ij,
    make_gap_force,
    make_pair_force,
)
from . import integrator
from .backend import CpuBackend
from .integrator import GATHER_HALF_KICK, GATHER_KICK_DRIFT, GATHER_ONLY
from .neighbor import (
    N_RUNS,
    carry_history,
    cell_grid,
    cell_of,
    cell_run,
    make_scan_run,
    pair_list,
    sort_segment,
)
from .space import min_image_plain

_cohesive_gpu = cuda.jit(device=True)(make_cohesive_force(cuda.jit(device=True)(exp_neg)))
_contact_gpu = cuda.jit(device=True)(make_contact_force(_cohesive_gpu))
_gap_gpu = cuda.jit(device=True)(make_gap_force(_cohesive_gpu))
pair_force_gpu = cuda.jit(device=True)(make_pair_force(_cohesive_gpu, _contact_gpu, _gap_gpu))
contact_ij_gpu = cuda.jit(device=True)(make_contact_ij(pair_force_gpu))
_range2 = cuda.jit(device=True)(interaction_range2)
# The integrator's a * b + c rounded once: the device's fma (the simulator's is plain Python).
_fma = getattr(cuda, "fma", None) or (lambda a, b, c: a * b + c)
_half_kick = cuda.jit(device=True)(integrator.make_half_kick(_fma))
_drift_one = cuda.jit(device=True)(integrator.make_drift(_fma))
_cell_of = cuda.jit(device=True)(cell_of)
_cell_run = cuda.jit(device=True)(cell_run)
_carry_history = cuda.jit(device=True)(carry_history)
_min_image = cuda.jit(device=True)(min_image_plain)
_scan_run = cuda.jit(device=True)(make_scan_run(_min_image))
_sort_segment = cuda.jit(device=True)(sort_segment)
THREADS = 128
SCAN_BLOCK = 256  # elements per block of the prefix sum


def available() -> bool:
    """True if a CUDA GPU (or the simulator) can be used."""
    try:
        return bool(cuda.is_available())
    except Exception:  # a missing driver raises on some installs
        return False


# Steps are queued in batches with no host check between them. ``due[0]`` holds the label of
# the first step whose drift took a grain past half the skin (NO_REBUILD while none did): the
# kernels of every later step of the batch return at once, and the host, reading ``due`` once
# per batch, rebuilds the list and goes on from the step after it.
NO_REBUILD = np.iinfo(np.int64).max

# Packed arrays, so that a step's kernels take few arguments (numba-cuda's launch costs a few
# microseconds per array argument): per grain ``grain`` (n, 18) = x | v | w | f | t | x_ref, per
# listed pair ``pair`` (cap, 9) = history | force | torque, and the constants ``cst`` = Lbox (3),
# inv_L (3), params (NPARAM), g (3), dt, half_skin2. The other kernels see them through views.
G_X, G_V, G_W, G_F, G_T, G_XREF = 0, 3, 6, 9, 12, 15  # columns of grain (kernels: constants)
P_HIST, P_F, P_T = 0, 3, 6  # columns of pair
GRAIN = {"x": G_X, "v": G_V, "w": G_W, "f": G_F, "t": G_T, "x_ref": G_XREF}
PAIR = {"hist": P_HIST, "pf": P_F, "pt": P_T}
NPARAM = 10
C_LBOX, C_INVL, C_PARAMS = 0, 3, 6
C_G = C_PARAMS + NPARAM
C_DT, C_HALF_SKIN2 = C_G + 3, C_G + 4


@cuda.jit
def _pairs(grain, frozen, row_start, nbr, pair, cst, label, due):
    i = cuda.grid(1)
    if i >= grain.shape[0] or due[0] < label:
        return
    x, v, w = grain[:, G_X:G_X + 3], grain[:, G_V:G_V + 3], grain[:, G_W:G_W + 3]
    hist = pair[:, P_HIST:P_HIST + 3]
    Lbox, inv_L, params = cst[C_LBOX:C_LBOX + 3], cst[C_INVL:C_INVL + 3], cst[C_PARAMS:C_G]
    rcut2 = _range2(params[P_A], params[P_RC])
    for k in range(row_start[i], row_start[i + 1]):
        j = nbr[k]
        dx, dy, dz = _min_image(x, i, j, Lbox, inv_L)
        if dx * dx + dy * dy + dz * dz >= rcut2:
            for m in range(9):
                pair[k, m] = 0.0
            continue
        r = contact_ij_gpu(i, j, k, dx, dy, dz, v, w, frozen, hist, params, params[P_DT])
        for m in range(3):
            pair[k, P_F + m] = r[m]
            pair[k, P_T + m] = r[3 + m]
            pair[k, P_HIST + m] = r[6 + m]


@cuda.jit
def _gather_kick(grain, frozen, row_start, rev_start, rev_pair, pair, cst, mode, label, due):
    # The sums, then the end of the step per mode (integrator.GATHER_*), as cpu._gather_kick.
    i = cuda.grid(1)
    if i >= grain.shape[0] or due[0] < label:
        return
    f0 = f1 = f2 = t0 = t1 = t2 = 0.0
    for k in range(row_start[i], row_start[i + 1]):
        f0 += pair[k, P_F]
        f1 += pair[k, P_F + 1]
        f2 += pair[k, P_F + 2]
        t0 += pair[k, P_T]
        t1 += pair[k, P_T + 1]
        t2 += pair[k, P_T + 2]
    for q in range(rev_start[i], rev_start[i + 1]):
        k = rev_pair[q]
        f0 -= pair[k, P_F]
        f1 -= pair[k, P_F + 1]
        f2 -= pair[k, P_F + 2]
        t0 += pair[k, P_T]
        t1 += pair[k, P_T + 1]
        t2 += pair[k, P_T + 2]
    grain[i, G_F] = f0
    grain[i, G_F + 1] = f1
    grain[i, G_F + 2] = f2
    grain[i, G_T] = t0
    grain[i, G_T + 1] = t1
    grain[i, G_T + 2] = t2
    if mode == GATHER_ONLY or frozen[i]:
        return
    x, v, w, x_ref = (grain[:, G_X:G_X + 3], grain[:, G_V:G_V + 3], grain[:, G_W:G_W + 3],
                     grain[:, G_XREF:G_XREF + 3])
    g = cst[C_G:C_G + 3]
    dt = cst[C_DT]
    h = 0.5 * dt
    _half_kick(i, v, w, f0, f1, f2, t0, t1, t2, g, h)
    if mode == GATHER_KICK_DRIFT:
        # The next step's first half kick, separate so rounding matches unfused steps.
        _half_kick(i, v, w, f0, f1, f2, t0, t1, t2, g, h)
        if _drift_one(i, x, v, dt, x_ref, cst[C_HALF_SKIN2]):
            cuda.atomic.min(due, 0, label)


@cuda.jit
def _kick_drift(grain, frozen, cst, label, due):
    i = cuda.grid(1)
    if i >= grain.shape[0] or frozen[i]:
        return
    x, v, w, x_ref = (grain[:, G_X:G_X + 3], grain[:, G_V:G_V + 3], grain[:, G_W:G_W + 3],
                     grain[:, G_XREF:G_XREF + 3])
    dt = cst[C_DT]
    _half_kick(i, v, w, grain[i, G_F], grain[i, G_F + 1], grain[i, G_F + 2], grain[i, G_T],
               grain[i, G_T + 1], grain[i, G_T + 2], cst[C_G:C_G + 3], 0.5 * dt)  # fmt: skip
    if _drift_one(i, x, v, dt, x_ref, cst[C_HALF_SKIN2]):
        cuda.atomic.min(due, 0, label)


def grain_views(d: dict) -> None:
    """``d["x"]``, ``d["v"]``, ... as (n, 3) views of ``d["grain"]``; the same for the pairs."""
    for k, c in GRAIN.items():
        d[k] = d["grain"][:, c : c + 3]
    for k, c in PAIR.items():
        d[k] = d["pair"][:, c : c + 3]


# --- the neighbour-list rebuild on the device --------------------------------------------------
# The same steps as neighbor.rebuild on the host: wrap the periodic sides, sort the grains by
# cell (stable: within a cell by their previous index), permute the per-grain arrays, count and
# fill the half-list rows with the same 9-run scan, sort each row ascending, carry the
# histories. Atomics only count or claim slots; every segment they fill is sorted afterwards, so
# the result does not depend on scheduling.


@cuda.jit
def _fill_i64(a, value, m):
    i = cuda.grid(1)
    if i < m:
        a[i] = value


@cuda.jit
def _bounds(x, lohi):
    # Min and max per axis: reduced in each block first, then one atomic per block and value
    # (atomics of every thread on six addresses would be served one at a time).
    sh = cuda.shared.array((6, THREADS), dtype=np.float64)
    tid = cuda.threadIdx.x
    i = cuda.grid(1)
    for a in range(3):
        sh[a, tid] = x[i, a] if i < x.shape[0] else math.inf
        sh[3 + a, tid] = x[i, a] if i < x.shape[0] else -math.inf
    cuda.syncthreads()
    half = THREADS // 2
    while half > 0:
        if tid < half:
            for a in range(3):
                sh[a, tid] = min(sh[a, tid], sh[a, tid + half])
                sh[3 + a, tid] = max(sh[3 + a, tid], sh[3 + a, tid + half])
        cuda.syncthreads()
        half //= 2
    if tid == 0:
        for a in range(3):
            cuda.atomic.min(lohi, a, sh[a, 0])
            cuda.atomic.max(lohi, 3 + a, sh[3 + a, 0])


@cuda.jit
def _wrap_and_cell(x, image, Lbox, lo, inv_cs, ncell, cell, counts):
    i = cuda.grid(1)
    if i >= x.shape[0]:
        return
    for a in range(2):  # periodic x/y (Lbox 0 on an open side)
        if Lbox[a] > 0.0:
            shift = math.floor(x[i, a] / Lbox[a])
            x[i, a] -= shift * Lbox[a]
            image[i, a] += int(shift)
    cx = min(max(int(math.floor((x[i, 0] - lo[0]) * inv_cs[0])), 0), ncell[0] - 1)
    cy = min(max(int(math.floor((x[i, 1] - lo[1]) * inv_cs[1])), 0), ncell[1] - 1)
    cz = min(max(int(math.floor((x[i, 2] - lo[2]) * inv_cs[2])), 0), ncell[2] - 1)
    c = (cz * ncell[1] + cy) * ncell[0] + cx
    cell[i] = c
    cuda.atomic.add(counts, c + 1, 1)


@cuda.jit
def _block_scan(a, m, sums):
    # Inclusive prefix sum of each SCAN_BLOCK-element block (Hillis-Steele in shared memory).
    sh = cuda.shared.array(SCAN_BLOCK, dtype=np.int64)
    tid = cuda.threadIdx.x
    i = cuda.blockIdx.x * SCAN_BLOCK + tid
    sh[tid] = a[i] if i < m else 0
    cuda.syncthreads()
    off = 1
    while off < SCAN_BLOCK:
        v = sh[tid - off] if tid >= off else 0
        cuda.syncthreads()
        sh[tid] += v
        cuda.syncthreads()
        off *= 2
    if i < m:
        a[i] = sh[tid]
    if tid == SCAN_BLOCK - 1:
        sums[cuda.blockIdx.x] = sh[tid]


@cuda.jit
def _add_block_offsets(a, m, sums):
    b = cuda.blockIdx.x
    i = b * SCAN_BLOCK + cuda.threadIdx.x
    if b > 0 and i < m:
        a[i] += sums[b - 1]


class Pool:
    """Grow-only device buffers by name, reused from one rebuild to the next: a rebuild then
    allocates nothing while the system does not grow (an allocation can stall the device).
    Buffers for pairs get 25 % headroom; kernels are given the used length, not the shape."""

    def __init__(self) -> None:
        self.bufs: dict[str, Any] = {}
        self.allocations = 0

    def get(self, name: str, length: int, dtype=np.int64, width: int = 0, headroom: float = 1.0):
        a = self.bufs.get(name)
        if a is None or a.shape[0] < length or a.dtype != np.dtype(dtype):
            cap = max(int(length * headroom), length, 1)
            a = cuda.device_array((cap, width) if width else cap, dtype)
            self.bufs[name] = a
            self.allocations += 1
        return a

    def swap(self, name: str, old) -> None:
        """Keep ``old`` (a buffer just replaced) as the next ``get(name)``'s candidate."""
        self.bufs[name] = old


def inclusive_scan(a, m: int, pool: Pool | None = None, level: int = 0) -> None:
    """In-place inclusive prefix sum of the first ``m`` entries of the int64 device array."""
    nb = (m + SCAN_BLOCK - 1) // SCAN_BLOCK
    if nb == 0:
        return
    sums = pool.get(f"scan{level}", nb) if pool is not None else cuda.device_array(nb, np.int64)
    _block_scan[nb, SCAN_BLOCK](a, m, sums)
    if nb > 1:
        inclusive_scan(sums, nb, pool, level + 1)
        _add_block_offsets[nb, SCAN_BLOCK](a, m, sums)


@cuda.jit
def _claim_slots(key, start, fill, out, m):
    # out[start[key[i]] + rank] = i, the rank claimed atomically (segments are sorted after).
    i = cuda.grid(1)
    if i < m:
        c = key[i]
        out[start[c] + cuda.atomic.add(fill, c, 1)] = i


@cuda.jit
def _sort_segments(start, vals, nseg):
    # Each segment start[s]:start[s+1] of vals sorted ascending (neighbor.sort_segment).
    s = cuda.grid(1)
    if s < nseg:
        _sort_segment(vals, start[s], start[s + 1])


@cuda.jit
def _permute_rows(src, dst, order):
    i = cuda.grid(1)
    if i < order.shape[0]:
        for m in range(src.shape[1]):
            dst[i, m] = src[order[i], m]


@cuda.jit
def _permute_1d(src, dst, order):
    i = cuda.grid(1)
    if i < order.shape[0]:
        dst[i] = src[order[i]]


@cuda.jit
def _invert(order, new_of_old, cell, cell_sorted):
    k = cuda.grid(1)
    if k < order.shape[0]:
        new_of_old[order[k]] = k
        cell_sorted[k] = cell[order[k]]


@cuda.jit
def _list_rows(x, frozen, cell_sorted, cell_start, ncell, periodic, Lbox, inv_L, rlist2,
               row_start, nbr, write):  # fmt: skip
    # Pass 1 (write = 0): row lengths into row_start[i + 1]. Pass 2: the rows into nbr.
    # The same cell runs as neighbor._scan_pairs (neighbor.cell_run).
    i = cuda.grid(1)
    if i >= x.shape[0]:
        return
    base = row_start[i] if write else 0
    cap = row_start[i + 1] - base if write else 0
    k = 0
    cx, cy, cz = _cell_of(cell_sorted[i], ncell)
    for r in range(N_RUNS):
        ja, jb = _cell_run(cx, cy, cz, r, cell_start, ncell, periodic)
        k = _scan_run(i, ja, jb, x, frozen, Lbox, inv_L, rlist2, nbr, base, k, cap)
    if not write:
        row_start[i + 1] = k


@cuda.jit
def _transfer_history(old_row_start, old_nbr, old_hist, new_of_old, row_start, nbr, hist):
    # As neighbor.transfer_history: each open contact's displacement to its new slot.
    oi = cuda.grid(1)
    if oi >= old_row_start.shape[0] - 1:
        return
    for k in range(old_row_start[oi], old_row_start[oi + 1]):
        _carry_history(oi, k, old_nbr, old_hist, new_of_old, row_start, nbr, hist)


@cuda.jit
def _zero_rows(a, m):
    k = cuda.grid(1)
    if k < m:
        for c in range(a.shape[1]):
            a[k, c] = 0.0


@cuda.jit
def _count_second(row_start, nbr, counts):
    i = cuda.grid(1)
    if i < row_start.shape[0] - 1:
        for k in range(row_start[i], row_start[i + 1]):
            cuda.atomic.add(counts, nbr[k] + 1, 1)


@cuda.jit
def _claim_second(row_start, nbr, rev_start, fill, rev_pair):
    i = cuda.grid(1)
    if i < row_start.shape[0] - 1:
        for k in range(row_start[i], row_start[i + 1]):
            j = nbr[k]
            rev_pair[rev_start[j] + cuda.atomic.add(fill, j, 1)] = k


@cuda.jit
def _copy_rows(src, dst):
    i = cuda.grid(1)
    if i < src.shape[0]:
        for m in range(src.shape[1]):
            dst[i, m] = src[i, m]


def _grid_for(n: int) -> int:
    return max((n + THREADS - 1) // THREADS, 1)


PER_GRAIN_2D = ("grain", "image")
PER_GRAIN_1D = ("frozen", "tag")


class DeviceList:
    """The neighbour-list rebuild on the GPU for a :class:`CudaBackend`'s device arrays ``d``.

    Two numbers cross to the host per rebuild (the grains' bounding box, the pair count); the
    buffers come from a grow-only :class:`Pool`, the old list's arrays kept for the next."""

    def __init__(self, sim) -> None:
        self.sim = sim
        self.periodic = cuda.to_device(sim.periodic.astype(np.int64))
        self.pool = Pool()

    def rebuild(self, d: dict, c: dict) -> int:
        """Rebuild in place of ``d``'s entries (``c``: the constants); returns the pair count."""
        sim, n, pool = self.sim, self.sim.n, self.pool
        g = _grid_for(n)
        lohi = pool.get("lohi", 6, np.float64)
        lohi.copy_to_device(np.array([np.inf] * 3 + [-np.inf] * 3))
        _bounds[g, THREADS](d["x"], lohi)
        b = lohi.copy_to_host()
        # Bounds before wrapping: only open sides use them, and those are not wrapped.
        lo, inv_cs, ncell = cell_grid(sim.box, sim.periodic, sim.list_range, b[:3], b[3:])
        ntot = int(np.prod(ncell))
        cell = pool.get("cell", n)
        cell_start = pool.get("cell_start", ntot + 1, headroom=1.25)
        _fill_i64[_grid_for(ntot + 1), THREADS](cell_start, 0, ntot + 1)
        dl, dinv = pool.get("lo", 3, np.float64), pool.get("inv_cs", 3, np.float64)
        dn = pool.get("ncell", 3)
        for dev, host in ((dl, lo), (dinv, inv_cs), (dn, ncell)):
            dev.copy_to_device(np.ascontiguousarray(host, dtype=dev.dtype))
        _wrap_and_cell[g, THREADS](d["x"], d["image"], c["Lbox"], dl, dinv, dn, cell, cell_start)
        inclusive_scan(cell_start, ntot + 1, pool)
        fill = pool.get("fill", ntot, headroom=1.25)
        _fill_i64[_grid_for(ntot), THREADS](fill, 0, ntot)
        order = pool.get("order", n)
        _claim_slots[g, THREADS](cell, cell_start, fill, order, n)
        _sort_segments[_grid_for(ntot), THREADS](cell_start, order, ntot)
        for k in PER_GRAIN_2D + PER_GRAIN_1D:
            src = d[k]
            dst = pool.get("grain_" + k, n, src.dtype, src.shape[1] if src.ndim == 2 else 0)
            (_permute_rows if k in PER_GRAIN_2D else _permute_1d)[g, THREADS](src, dst, order)
            pool.swap("grain_" + k, src)
            d[k] = dst
        grain_views(d)
        new_of_old = pool.get("new_of_old", n)
        cell_sorted = pool.get("cell_sorted", n)
        _invert[g, THREADS](order, new_of_old, cell, cell_sorted)
        # Rows: count, prefix sum, fill, sort ascending (as neighbor._compact).
        row_start = pool.get("row_start", n + 1)
        _fill_i64[1, 1](row_start, 0, 1)
        rl2 = sim.list_range * sim.list_range
        args = (d["x"], d["frozen"], cell_sorted, cell_start, dn, self.periodic, c["Lbox"],
                c["inv_L"], rl2, row_start)  # fmt: skip
        _list_rows[g, THREADS](*args, d["nbr"], 0)
        inclusive_scan(row_start, n + 1, pool)
        npair = int(row_start[n : n + 1].copy_to_host()[0])
        cap = max(npair, 1)
        nbr = pool.get("nbr", cap, headroom=1.25)
        _list_rows[g, THREADS](*args, nbr, 1)
        _sort_segments[g, THREADS](row_start, nbr, n)
        pair = pool.get("pair", cap, np.float64, 9, headroom=1.25)
        _zero_rows[_grid_for(cap), THREADS](pair, cap)
        _transfer_history[g, THREADS](d["row_start"], d["nbr"], d["hist"], new_of_old, row_start,
                                      nbr, pair[:, P_HIST:P_HIST + 3])  # fmt: skip
        for k, new in (("row_start", row_start), ("nbr", nbr), ("pair", pair)):
            pool.swap(k, d[k])  # the old list: the next rebuild's buffers
            d[k] = new
        grain_views(d)
        self.reverse(d, npair)
        _copy_rows[g, THREADS](d["x"], d["x_ref"])
        return npair

    def reverse(self, d: dict, npair: int) -> None:
        """For each grain j the pairs (i, j), i < j, in increasing pair index (the gather order
        the host had before: a fixed order, so sums do not depend on scheduling)."""
        n, pool = self.sim.n, self.pool
        g = _grid_for(n)
        rev_start = pool.get("rev_start", n + 1)
        _fill_i64[_grid_for(n + 1), THREADS](rev_start, 0, n + 1)
        _count_second[g, THREADS](d["row_start"], d["nbr"], rev_start)
        inclusive_scan(rev_start, n + 1, pool)
        fill = pool.get("rev_fill", n)
        _fill_i64[g, THREADS](fill, 0, n)
        cap = max(npair, 1)
        rev_pair = pool.get("rev_pair", cap, headroom=1.25)
        _claim_second[g, THREADS](d["row_start"], d["nbr"], rev_start, fill, rev_pair)
        _sort_segments[g, THREADS](rev_start, rev_pair, n)
        d.update(rev_start=rev_start, rev_pair=rev_pair)


# --- the samplers' loops (``measure.deposits`` holds what each grain and pair adds): the bins
# take atomic adds, so GPU profiles agree with the CPU's to round-off but are not bit-reproducible
# from run to run (the trajectory itself is).


@cuda.jit(device=True)
def _atomic_add(acc, b, m, value):
    cuda.atomic.add(acc, (b, m), value)


_grain_deposit = cuda.jit(device=True)(
    deposits.make_grain_deposit(cuda.jit(device=True)(deposits.slab_volume), _atomic_add)
)
_pair_deposit = cuda.jit(device=True)(
    deposits.make_pair_deposit(contact_ij_gpu, _min_image,
                               cuda.jit(device=True)(deposits.branch_share), _atomic_add)
)  # fmt: skip
_slab_contact = cuda.jit(device=True)(deposits.slab_contact)


@cuda.jit
def _grain_sums_gpu(x, v, frozen, dz, nbins, acc):
    i = cuda.grid(1)
    if i < x.shape[0]:
        _grain_deposit(acc, i, x, v, frozen, dz, nbins)


@cuda.jit
def _pair_sums_gpu(x, v, w, frozen, row_start, nbr, hist, Lbox, inv_L, params, dz, nbins, acc):
    i = cuda.grid(1)
    if i >= x.shape[0]:
        return
    rcut2 = _range2(params[P_A], params[P_RC])
    for k in range(row_start[i], row_start[i + 1]):
        _pair_deposit(acc, i, k, x, v, w, frozen, nbr, hist, Lbox, inv_L, params, rcut2, dz,
                      nbins)  # fmt: skip


@cuda.jit
def _add_rows(acc, one):
    b = cuda.grid(1)
    if b < acc.shape[0]:
        for m in range(acc.shape[1]):
            acc[b, m] += one[b, m]


@cuda.jit
def _slab_keys(x, tag, row_start, nbr, Lbox, inv_L, zlo, zhi, r2, start, keys, write):
    # Pass 1 (write = 0): each grain's count into start[i + 1]; pass 2: the keys.
    i = cuda.grid(1)
    n = x.shape[0]
    if i >= n:
        return
    k = start[i] if write else 0
    for q in range(row_start[i], row_start[i + 1]):
        j = nbr[q]
        dx, dy, dz = _min_image(x, i, j, Lbox, inv_L)
        if _slab_contact(dx, dy, dz, x[i, 2], zlo, zhi, r2):
            if write:
                a, b = tag[i], tag[j]
                keys[k] = min(a, b) * n + max(a, b)
            k += 1
    if not write:
        start[i + 1] = k


class CudaBackend(CpuBackend):
    """Runs a :class:`~chuteflow.engine.simulation.Simulation` on the GPU: the CPU backend's
    host work (the first list, forces at set-up, a rebuild after the law changed) plus a device
    copy of the state that the steps and the samplers' loops use.

    The state stays on the device between ``advance`` calls and the neighbour list is rebuilt
    there. The host arrays are fetched (``to_host``) only when host code reads them after a
    run (``host_stale``); the samplers run on the device and read none of them. The device
    copy is uploaded again only after the host state changed (``host_changed``).
    """

    name = "cuda"

    def __init__(self, sim) -> None:
        if not available():
            raise RuntimeError(
                "device 'cuda': no CUDA GPU or driver found (pip install 'chuteflow[cuda]' on a "
                "machine with an NVIDIA GPU; NUMBA_ENABLE_CUDASIM=1 runs the simulator)"
            )
        super().__init__(sim)
        self.list = DeviceList(sim)
        self._uploaded = False  # the device copy is the current state
        self._list_on_host = True  # False after a device rebuild, until the next to_host
        self.host_stale = False  # True after a run, until to_host()
        self.npair = 0
        self.batch = 64  # steps queued per read of the device

    def _upload(self) -> None:
        sim, g, p = self.sim, self.sim.grains, self.sim.pairs
        grain = np.hstack([getattr(g, k) for k in GRAIN])
        self.npair = p.npair
        pair = np.zeros((max(self.npair, 1), 9))  # every pair array non-empty
        pair[: self.npair, P_HIST : P_HIST + 3] = p.hist
        self.d = {k: cuda.to_device(np.ascontiguousarray(getattr(g, k)))
                  for k in ("frozen", "tag", "image")}  # fmt: skip
        self.d["row_start"] = cuda.to_device(p.row_start)
        self.d["nbr"] = cuda.to_device(p.nbr if self.npair else np.zeros(1, np.int64))
        self.d.update(grain=cuda.to_device(grain), pair=cuda.to_device(pair))
        grain_views(self.d)
        self.d["due"] = cuda.to_device(np.array([NO_REBUILD], np.int64))
        self.list.reverse(self.d, self.npair)
        sp = sim.space
        cst = np.concatenate([sp.Lbox, sp.inv_L, sim.params, sim.gravity,
                              [sim.dt, sim.half_skin2]])  # fmt: skip
        assert sim.params.shape == (NPARAM,) and cst.shape == (C_HALF_SKIN2 + 1,)
        self.cst = cuda.to_device(cst)
        # Views for the samplers and the rebuild, which take the arrays one by one.
        self.c = {"Lbox": self.cst[C_LBOX : C_LBOX + 3], "inv_L": self.cst[C_INVL : C_INVL + 3],
                  "params": self.cst[C_PARAMS:C_G], "g": self.cst[C_G : C_G + 3]}  # fmt: skip
        self._list_on_host = True
        self._uploaded = True

    def ensure_uploaded(self) -> None:
        """Upload the host state if it changed since the device copy was made (gravity, a host
        rebuild, a first run)."""
        if not self._uploaded:
            self._upload()

    def host_changed(self) -> None:
        super().host_changed()
        self._uploaded = False

    def to_host(self) -> None:
        """Copy the device state into the host arrays (``sim.grains``, ``sim.pairs``)."""
        if not self.host_stale:
            return
        self.host_stale = False  # first: the simulation's arrays below are the host's as they are
        sim, d, p = self.sim, self.d, self.npair
        g = sim.grains
        grain = d["grain"].copy_to_host()
        for k in ("x", "v", "w", "f", "t"):
            setattr(g, k, np.ascontiguousarray(grain[:, GRAIN[k] : GRAIN[k] + 3]))
        hist = np.ascontiguousarray(d["pair"][:p].copy_to_host()[:, P_HIST:P_HIST + 3]) \
            if p else np.zeros((0, 3))  # fmt: skip
        if self._list_on_host:
            sim.pairs.hist = hist
            sim.pairs.history_changed()  # should the CPU take over
        else:  # the device renumbered and rebuilt: bring all of it back
            for k in ("frozen", "tag", "image"):
                setattr(g, k, d[k].copy_to_host())
            g.x_ref = np.ascontiguousarray(grain[:, G_XREF : G_XREF + 3])
            nbr = d["nbr"][:p].copy_to_host() if p else np.zeros(0, np.int64)
            sim.pairs = pair_list(g.x, d["row_start"].copy_to_host(), nbr, hist, sim.space)
            self._list_on_host = True

    # --- the samplers' loops on the device: only the sums and keys come back --------------

    def new_sums(self, nbins: int, init: np.ndarray | None = None):
        return cuda.to_device(np.zeros((nbins, NACC)) if init is None else init)

    def add_profile_sums(self, sums, dz: float, nbins: int,
                         momentum: tuple[np.ndarray, ...] = ()) -> None:  # fmt: skip
        self.ensure_uploaded()
        d, c, g = self.d, self.c, _grid_for(self.sim.n)
        if momentum:  # this sample's grain sums alone first, for its momentum
            one = cuda.to_device(np.zeros((nbins, NACC)))
            _grain_sums_gpu[g, THREADS](d["x"], d["v"], d["frozen"], dz, nbins, one)
            host = one.copy_to_host()
            for m in momentum:
                m[:] = host[:, MOM : MOM + 3]
            _add_rows[_grid_for(nbins), THREADS](sums, one)
        else:
            _grain_sums_gpu[g, THREADS](d["x"], d["v"], d["frozen"], dz, nbins, sums)
        _pair_sums_gpu[g, THREADS](d["x"], d["v"], d["w"], d["frozen"], d["row_start"], d["nbr"],
                                   d["hist"], c["Lbox"], c["inv_L"], c["params"], dz, nbins,
                                   sums)  # fmt: skip

    def read_sums(self, sums) -> np.ndarray:
        return sums.copy_to_host()

    def slab_contact_keys(self, zlo: float, zhi: float, r2: float) -> np.ndarray:
        self.ensure_uploaded()
        d, c, n = self.d, self.c, self.sim.n
        g = _grid_for(n)
        start = cuda.device_array(n + 1, np.int64)
        _fill_i64[_grid_for(n + 1), THREADS](start, 0, n + 1)
        args = (d["x"], d["tag"], d["row_start"], d["nbr"], c["Lbox"], c["inv_L"], zlo, zhi, r2,
                start)  # fmt: skip
        keys = cuda.device_array(1, np.int64)
        _slab_keys[g, THREADS](*args, keys, 0)
        inclusive_scan(start, n + 1)
        total = int(start[n : n + 1].copy_to_host()[0])
        if total == 0:
            return np.zeros(0, np.int64)
        keys = cuda.device_array(total, np.int64)
        _slab_keys[g, THREADS](*args, keys, 1)
        return keys.copy_to_host()

    def _launch(self, kernel, *args) -> None:
        kernel[_grid_for(self.sim.n), THREADS](*args)

    def _pairs(self, label: int) -> None:
        d = self.d
        self._launch(_pairs, d["grain"], d["frozen"], d["row_start"], d["nbr"], d["pair"],
                     self.cst, label, d["due"])  # fmt: skip

    def _gather(self, mode: int, label: int) -> None:
        d = self.d
        self._launch(_gather_kick, d["grain"], d["frozen"], d["row_start"], d["rev_start"],
                     d["rev_pair"], d["pair"], self.cst, mode, label, d["due"])  # fmt: skip

    def _device_rebuild(self) -> None:
        self.npair = self.list.rebuild(self.d, self.c)
        self.sim.n_rebuilds += 1
        self._list_on_host = False

    def advance(self, steps: int) -> None:
        """``steps`` velocity-Verlet steps, the same scheme as ``cpu.advance``, queued ``batch``
        at a time: one read of the device (``due``) per batch while no rebuild is due."""
        if steps <= 0:
            return
        self.ensure_uploaded()
        d, sim = self.d, self.sim
        # Labels count from the run's first step; the first drift is step -1's.
        self._launch(_kick_drift, d["grain"], d["frozen"], self.cst, -1, d["due"])
        done = queued = 0
        while True:
            due = int(d["due"].copy_to_host()[0])
            # Steps done: the batch, or those up to the drift that asked for a rebuild.
            reached = done + queued if due == NO_REBUILD else due + 1
            sim.step += reached - done
            done = reached
            if due != NO_REBUILD:
                d["due"].copy_to_device(np.array([NO_REBUILD], np.int64))
                self._device_rebuild()
            if done >= steps:
                break
            queued = min(self.batch, steps - done)
            for k in range(done, done + queued):
                self._pairs(k)
                self._gather(GATHER_HALF_KICK if k == steps - 1 else GATHER_KICK_DRIFT, k)
        self.host_stale = True
