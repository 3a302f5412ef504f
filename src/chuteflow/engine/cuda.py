"""GPU loop skeletons (numba-cuda) for the same model: the contact law is ``model.pair_force``
compiled with ``cuda.jit(device=True)``; only the loops differ from ``cpu.py``.

One kernel per step, one thread per grain: it walks the grain's full neighbour row (each pair
of the half list in the rows of both its grains), sums the forces and torques in registers in
the row's fixed order, and kicks and drifts the grain: no per-pair force arrays and no atomics
on forces, so results do not depend on scheduling. The state is double-buffered (a step reads
one plane and writes the other). A grain that moved more than half the skin sets a flag; the
neighbour list is then rebuilt on the GPU (:class:`DeviceList`) with the same rules as
``neighbor.py``, so the renumbering, the half list and the carried histories are those of the
CPU rebuild, entry for entry; the full list is made from the half list.

Steps are queued a batch at a time with 7 array arguments each (packed: ``grain2``, ``hist2``,
``cst``), the host reading one small status array back per batch (:func:`next_batch` ends a
batch where the next rebuild is expected). The rebuild is queued whole and reads nothing back:
the bounds and the cell grid stay on the device, its buffers are grow-only with an overflow
flag in the status.

Runs under numba's CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``) for tests without a GPU.
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from typing import Any

import numba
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
from .integrator import GATHER_HALF_KICK, GATHER_KICK_DRIFT
from .neighbor import (
    MAX_CELLS_PER_SIDE,
    MAX_TOTAL_CELLS,
    N_RUNS,
    carry_history,
    cell_grid,
    cell_grid_into,
    cell_of,
    cell_run,
    first_run,
    make_scan_run,
    pair_list,
    sort_segment,
)
from .skin import layer_sum, make_frame_velocity, make_skin_r2, profile_from_sums
from .space import min_image_plain

_cohesive_gpu = cuda.jit(device=True)(make_cohesive_force(cuda.jit(device=True)(exp_neg)))
_contact_gpu = cuda.jit(device=True)(make_contact_force(_cohesive_gpu))
_gap_gpu = cuda.jit(device=True)(make_gap_force(_cohesive_gpu))
pair_force_gpu = cuda.jit(device=True)(make_pair_force(_cohesive_gpu, _contact_gpu, _gap_gpu))
contact_ij_gpu = cuda.jit(device=True)(make_contact_ij(pair_force_gpu))
_range2 = cuda.jit(device=True)(interaction_range2)


@cuda.jit(device=True)
def _fma(a, b, c):
    # The integrator's a * b + c rounded once (the simulator's is plain Python). A device
    # function: the intrinsic itself cannot be handed to a factory as a value.
    return cuda.fma(a, b, c)


_half_kick = cuda.jit(device=True)(integrator.make_half_kick(_fma))
_drift_one = cuda.jit(device=True)(integrator.make_drift(_fma))
_skin_r2 = cuda.jit(device=True)(make_skin_r2(_fma))
_frame_velocity = cuda.jit(device=True)(make_frame_velocity(_fma))
_layer_sum = cuda.jit(device=True)(layer_sum)
_profile_from_sums = cuda.jit(device=True)(profile_from_sums)
_cell_of = cuda.jit(device=True)(cell_of)
_cell_grid_into = cuda.jit(device=True)(cell_grid_into)
_cell_run = cuda.jit(device=True)(cell_run)
_first_run = cuda.jit(device=True)(first_run)
_carry_history = cuda.jit(device=True)(carry_history)
_min_image = cuda.jit(device=True)(min_image_plain)
_scan_run = cuda.jit(device=True)(make_scan_run(_min_image))
_sort_segment = cuda.jit(device=True)(sort_segment)
THREADS = 128
# Elements per block of the prefix sum: the most threads a block has (3 launches for up to 1e6
# entries), but 256 under the simulator, which runs a Python thread per CUDA thread (a rebuild
# took 10 s there with 1024, 3.6 s with 256).
SCAN_BLOCK = 256 if numba.config.ENABLE_CUDASIM else 1024


NO_GPU = ("no CUDA GPU or driver found (pip install 'chuteflow[cuda]' on a machine with an "
          "NVIDIA GPU; NUMBA_ENABLE_CUDASIM=1 runs the simulator)")


def available() -> bool:
    """True if a CUDA GPU (or the simulator) can be used."""
    try:
        return bool(cuda.is_available())
    except Exception:  # a missing driver raises on some installs
        return False


# Steps are queued in batches with no host check between them. The status ``st`` (int64) is
# the one array the host reads, once per batch: st[ST_DUE] holds the label of the first step
# whose drift took a grain past half the skin (NO_REBUILD while none did), and the kernels of
# every later step return at once; the host then queues a rebuild and goes on from the step
# after it. The rebuild reads nothing back: it writes the pair count (st[ST_NPAIR]) and, where
# a grow-only buffer was too small, a flag and the size it needed. Too few cells: the grid is
# coarser (a correct list, another numbering than the CPU's) and the next rebuild gets more.
# Too few pairs: the list is not written, st[ST_DUE] = REBUILD_FAILED makes the queued steps
# return, and the host fills it again into larger buffers (``DeviceList.refill``).
# st[ST_REF]: the label of the drift whose positions the list was built at, so that each step
# knows how long ago that was (the skin test, ``skin``).
NO_REBUILD = np.iinfo(np.int64).max
REBUILD_FAILED = -2  # below every step's label
ST_DUE, ST_NPAIR, ST_FLAGS, ST_NEED_CELLS, ST_NEED_PAIRS, ST_REF = range(6)
FLAG_CELLS, FLAG_PAIRS = 1, 2

# The state is double-buffered: a step reads plane ``s`` of ``grain2`` and ``hist2`` and writes
# plane ``1 - s``, so that one kernel per step can take every grain's neighbours at time t while
# it writes each grain's state at t + dt (no thread reads what another writes in the same step).
# Per grain ``grain2[s]`` (n, 19) = x | v | w | f | t | x_ref | u_ref; per listed pair
# ``hist2[s]`` (cap, 3), the tangential displacement; the constants ``cst`` = Lbox (3), inv_L
# (3), params (NPARAM: dt among them, for the law and the kicks), g (3), the skin test's skin
# and r_int, and the list's frame (shear, base_speed: written by each rebuild). The rebuild and
# the samplers see the current plane through views (``set_plane``). Few array arguments:
# numba-cuda's launch costs a few microseconds each.
G_X, G_V, G_W, G_F, G_T, G_XREF, G_UREF = 0, 3, 6, 9, 12, 15, 18  # columns (kernels: constants)
N_GRAIN_COLS = 19
GRAIN = {"x": G_X, "v": G_V, "w": G_W, "f": G_F, "t": G_T, "x_ref": G_XREF}  # (n, 3) each
NPARAM = 10
C_LBOX, C_INVL, C_PARAMS = 0, 3, 6
C_G = C_PARAMS + NPARAM
C_SKIN, C_REACH, C_SHEAR, C_BASE = C_G + 3, C_G + 4, C_G + 5, C_G + 6
N_CST = C_BASE + 1
# An entry of the full list: the listed (half-list) pair k and the other grain j, as k << 32 | j.
LOW32 = 0xFFFFFFFF


@cuda.jit
def _step(grain2, frozen, fstart, fent, hist2, cst, s, mode, label, st):
    # One velocity-Verlet step of grain i over its full row (each pair of the half list appears
    # in the rows of both its grains): the forces are summed in registers, in the row's order.
    # Both grains of pair k = (a, b), a < b, call the contact law with the same arguments (the
    # separation r_a - r_b, the displacement hist[k]), so they get the same numbers to the bit;
    # a adds the force, b subtracts it, both add the torque (equal radii), and a alone writes
    # the new displacement. Then the end of the step per mode (GATHER_HALF_KICK or
    # GATHER_KICK_DRIFT of integrator).
    i = cuda.grid(1)
    if i >= grain2.shape[1] or st[ST_DUE] < label:
        return
    ga, gb = grain2[s], grain2[1 - s]
    x, v, w = ga[:, G_X:G_X + 3], ga[:, G_V:G_V + 3], ga[:, G_W:G_W + 3]
    hist, hist_new = hist2[s], hist2[1 - s]
    Lbox, inv_L, params = cst[C_LBOX:C_LBOX + 3], cst[C_INVL:C_INVL + 3], cst[C_PARAMS:C_G]
    dt = params[P_DT]
    rcut2 = _range2(params[P_A], params[P_RC])
    f0 = f1 = f2 = t0 = t1 = t2 = 0.0
    for q in range(fstart[i], fstart[i + 1]):
        e = fent[q]
        j = e & LOW32
        k = e >> 32
        a, b = min(i, j), max(i, j)
        dx, dy, dz = _min_image(x, a, b, Lbox, inv_L)
        if dx * dx + dy * dy + dz * dz >= rcut2:
            if a == i:
                hist_new[k, 0] = 0.0
                hist_new[k, 1] = 0.0
                hist_new[k, 2] = 0.0
            continue
        r = contact_ij_gpu(a, b, k, dx, dy, dz, v, w, frozen, hist, params, dt)
        if a == i:
            f0 += r[0]
            f1 += r[1]
            f2 += r[2]
            hist_new[k, 0], hist_new[k, 1], hist_new[k, 2] = r[6], r[7], r[8]
        else:
            f0 -= r[0]
            f1 -= r[1]
            f2 -= r[2]
        t0 += r[3]
        t1 += r[4]
        t2 += r[5]
    for m in range(N_GRAIN_COLS):
        gb[i, m] = ga[i, m]
    gb[i, G_F], gb[i, G_F + 1], gb[i, G_F + 2] = f0, f1, f2
    gb[i, G_T], gb[i, G_T + 1], gb[i, G_T + 2] = t0, t1, t2
    if frozen[i]:
        return
    x, v, w, x_ref = (gb[:, G_X:G_X + 3], gb[:, G_V:G_V + 3], gb[:, G_W:G_W + 3],
                      gb[:, G_XREF:G_XREF + 3])  # fmt: skip
    g = cst[C_G:C_G + 3]
    h = 0.5 * dt
    _half_kick(i, v, w, f0, f1, f2, t0, t1, t2, g, h)
    if mode == GATHER_KICK_DRIFT:
        # The next step's first half kick, separate so rounding matches unfused steps.
        _half_kick(i, v, w, f0, f1, f2, t0, t1, t2, g, h)
        if _drift_tested(i, x, v, x_ref, gb[:, G_UREF], dt, cst, label - st[ST_REF]):
            cuda.atomic.min(st, ST_DUE, label)


@cuda.jit(device=True)
def _drift_tested(i, x, v, x_ref, u_ref, dt, cst, since):
    # integrator.drift with the skin test of positions ``since`` drifts after the rebuild, as
    # cpu.skin_test.
    s = since * dt
    r2 = _skin_r2(cst[C_SKIN], cst[C_REACH], cst[C_SHEAR], cst[C_BASE], s)
    return _drift_one(i, x, v, dt, x_ref, u_ref, s, r2)


@cuda.jit
def _kick_drift(grain, frozen, cst, label, st):
    # A run's first half kick and drift, in place on the current plane.
    i = cuda.grid(1)
    if i >= grain.shape[0] or frozen[i]:
        return
    x, v, w, x_ref = (grain[:, G_X:G_X + 3], grain[:, G_V:G_V + 3], grain[:, G_W:G_W + 3],
                     grain[:, G_XREF:G_XREF + 3])
    dt = cst[C_PARAMS + P_DT]
    _half_kick(i, v, w, grain[i, G_F], grain[i, G_F + 1], grain[i, G_F + 2], grain[i, G_T],
               grain[i, G_T + 1], grain[i, G_T + 2], cst[C_G:C_G + 3], 0.5 * dt)  # fmt: skip
    if _drift_tested(i, x, v, x_ref, grain[:, G_UREF], dt, cst, label - st[ST_REF]):
        cuda.atomic.min(st, ST_DUE, label)


def set_plane(d: dict, s: int) -> None:
    """Make plane ``s`` the current state: ``d["grain"]``, ``d["hist"]`` and the (n, 3) views
    ``d["x"]``, ``d["v"]``, ... of it."""
    d["plane"] = s
    d["grain"] = d["grain2"][s]
    d["hist"] = d["hist2"][s]
    for k, c in GRAIN.items():
        d[k] = d["grain"][:, c : c + 3]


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
def _set_status(st, slot, value):
    # On the device: a copy from the host would wait for the steps queued before.
    if cuda.grid(1) == 0:
        st[slot] = value


@cuda.jit
def _zero_two(a, ma, b, mb):
    i = cuda.grid(1)
    if i < ma:
        a[i] = 0
    if i < mb:
        b[i] = 0


@cuda.jit
def _begin_rebuild(st, lohi):
    # On the device, so that neither waits for the steps queued before (a copy to the device
    # from the host's memory does).
    if cuda.grid(1) == 0:
        st[ST_DUE] = NO_REBUILD
        st[ST_FLAGS] = 0
        for a in range(3):
            lohi[a] = math.inf
            lohi[3 + a] = -math.inf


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
def _cell_grid(lohi, Lbox, periodic, cs, cap, cgrid, ncell, st):
    # neighbor.cell_grid on the device, the bounds read in place; coarser if the grid needs
    # more than the cap - 1 cells that cell_start holds.
    if cuda.grid(1) != 0:
        return
    _cell_grid_into(Lbox, periodic, cs, lohi, MAX_TOTAL_CELLS, cgrid, ncell)
    need = ncell[0] * ncell[1] * ncell[2] + 1
    if need > cap:
        st[ST_FLAGS] |= FLAG_CELLS
        st[ST_NEED_CELLS] = need
        _cell_grid_into(Lbox, periodic, cs, lohi, cap - 1, cgrid, ncell)


@cuda.jit
def _wrap_and_cell(x, image, Lbox, cgrid, ncell, cell, counts):
    # cgrid = lo (3) | inv_cs (3) of neighbor.cell_grid
    i = cuda.grid(1)
    if i >= x.shape[0]:
        return
    for a in range(2):  # periodic x/y (Lbox 0 on an open side)
        if Lbox[a] > 0.0:
            shift = math.floor(x[i, a] / Lbox[a])
            x[i, a] -= shift * Lbox[a]
            image[i, a] += int(shift)
    cx = min(max(int(math.floor((x[i, 0] - cgrid[0]) * cgrid[3])), 0), ncell[0] - 1)
    cy = min(max(int(math.floor((x[i, 1] - cgrid[1]) * cgrid[4])), 0), ncell[1] - 1)
    cz = min(max(int(math.floor((x[i, 2] - cgrid[2]) * cgrid[5])), 0), ncell[2] - 1)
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
    The headroom is in the lengths asked for (``DeviceList.grow``); kernels are given the used
    length, not the shape."""

    def __init__(self) -> None:
        self.bufs: dict[str, Any] = {}
        self.allocations = 0

    def get(self, name: str, length: int, dtype=np.int64, width: int = 0, planes: int = 0):
        """A buffer of at least ``length`` rows: shape (cap,), (cap, width) or, with ``planes``,
        (planes, cap, width)."""
        a = self.bufs.get(name)
        rows = None if a is None else a.shape[1 if planes else 0]
        if a is None or rows < length or a.dtype != np.dtype(dtype):
            cap = max(length, 1)
            shape = (cap, width) if width else (cap,)
            a = cuda.device_array((planes, *shape) if planes else shape, dtype)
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
def _permute_grains(order, cell, grain, image, frozen, tag, grain_new, image_new, frozen_new,
                    tag_new, new_of_old, cell_sorted):  # fmt: skip
    # Every per-grain array in cell order at once; x_ref = x, where the new list is built.
    k = cuda.grid(1)
    if k >= order.shape[0]:
        return
    o = order[k]
    for m in range(N_GRAIN_COLS):
        grain_new[k, m] = grain[o, m]
    for m in range(3):
        grain_new[k, G_XREF + m] = grain[o, G_X + m]
        image_new[k, m] = image[o, m]
    frozen_new[k] = frozen[o]
    tag_new[k] = tag[o]
    new_of_old[o] = k
    cell_sorted[k] = cell[o]


@cuda.jit
def _layer_sums(v, frozen, cell_start, ncell, vsum, count):
    # Each layer of cells' sum of x velocities and grain count (skin.shear_frame), in order.
    k = cuda.grid(1)
    if k < ncell[2]:
        nxy = ncell[0] * ncell[1]
        i0, i1 = cell_start[k * nxy], cell_start[(k + 1) * nxy]
        vsum[k] = _layer_sum(i0, i1, v, frozen)
        count[k] = i1 - i0


@cuda.jit
def _frame_profile(ncell, cgrid, vsum, count, U, cst, st, ref_label, shear):
    # The profile and its steepest slope into cst (0 for a fixed frame); the rebuild's label.
    if cuda.grid(1) != 0:
        return
    st[ST_REF] = ref_label
    cst[C_BASE] = 0.0
    cst[C_SHEAR] = 0.0
    if shear:
        cst[C_SHEAR] = _profile_from_sums(vsum, count, ncell[2], U) * cgrid[5]


@cuda.jit
def _frame_grains(grain, frozen, U, ncell, cgrid, cst, shear):
    # Each grain's reference velocity; the frozen grains' largest |U| (skin.shear_frame).
    i = cuda.grid(1)
    if i >= grain.shape[0]:
        return
    u = _frame_velocity(grain[i, G_X + 2], U, ncell[2], cgrid[2], cgrid[5]) if shear else 0.0
    if frozen[i]:
        grain[i, G_UREF] = 0.0
        cuda.atomic.max(cst, C_BASE, abs(u))
    else:
        grain[i, G_UREF] = u


@cuda.jit
def _list_rows(x, frozen, cell_sorted, cell_start, ncell, periodic, Lbox, inv_L, rlist2,
               row_start, nbr, hist, cap, st, write):  # fmt: skip
    # Pass 1 (write = 0): row lengths into row_start[i + 1]. Pass 2: the rows into nbr, each
    # sorted ascending (as neighbor._compact), their histories zeroed, if all fit in ``cap``
    # (else the flag, and no row written). The same cell runs as neighbor._scan_pairs.
    i = cuda.grid(1)
    n = x.shape[0]
    if i >= n:
        return
    if not write:
        if i == 0:
            row_start[0] = 0
    elif row_start[n] > cap:
        if i == 0:
            st[ST_FLAGS] |= FLAG_PAIRS
            st[ST_NEED_PAIRS] = row_start[n]
            st[ST_DUE] = REBUILD_FAILED
        return
    elif i == 0:
        st[ST_NPAIR] = row_start[n]
        st[ST_DUE] = NO_REBUILD
    base = row_start[i] if write else 0
    cap = row_start[i + 1] - base if write else 0
    k = 0
    cx, cy, cz = _cell_of(cell_sorted[i], ncell)
    for r in range(_first_run(periodic), N_RUNS):
        ja, jb = _cell_run(cx, cy, cz, r, cell_start, ncell, periodic)
        k = _scan_run(i, ja, jb, x, frozen, Lbox, inv_L, rlist2, nbr, base, k, cap)
    if not write:
        row_start[i + 1] = k
        return
    _sort_segment(nbr, base, base + k)
    for q in range(base, base + k):
        for m in range(3):
            hist[q, m] = 0.0


@cuda.jit
def _transfer_history(old_row_start, old_nbr, old_hist, new_of_old, row_start, nbr, hist, st):
    # As neighbor.transfer_history: each open contact's displacement to its new slot.
    oi = cuda.grid(1)
    if oi >= old_row_start.shape[0] - 1 or st[ST_FLAGS] & FLAG_PAIRS:
        return
    for k in range(old_row_start[oi], old_row_start[oi + 1]):
        _carry_history(oi, k, old_nbr, old_hist, new_of_old, row_start, nbr, hist)


@cuda.jit
def _count_second(row_start, nbr, counts, owner, fill, st):
    i = cuda.grid(1)
    if i < row_start.shape[0] - 1 and not st[ST_FLAGS] & FLAG_PAIRS:
        fill[i] = 0  # the claims come in a later kernel
        for k in range(row_start[i], row_start[i + 1]):
            cuda.atomic.add(counts, nbr[k] + 1, 1)
            owner[k] = i


@cuda.jit
def _claim_second(row_start, nbr, rev_start, fill, rev_pair, st):
    i = cuda.grid(1)
    if i < row_start.shape[0] - 1 and not st[ST_FLAGS] & FLAG_PAIRS:
        for k in range(row_start[i], row_start[i + 1]):
            j = nbr[k]
            rev_pair[rev_start[j] + cuda.atomic.add(fill, j, 1)] = k


@cuda.jit
def _full_rows(row_start, nbr, rev_start, rev_pair, owner, fstart, fent, st):
    # Grain i's full row: the pairs (a, i), a < i, in increasing a, then its own row (i, b):
    # ascending in the other grain. Its start is the two lists' starts added.
    i = cuda.grid(1)
    n = row_start.shape[0] - 1
    if i > n or st[ST_FLAGS] & FLAG_PAIRS:
        return
    fstart[i] = row_start[i] + rev_start[i]
    if i == n:
        return
    q = row_start[i] + rev_start[i]
    for r in range(rev_start[i], rev_start[i + 1]):
        k = rev_pair[r]
        fent[q] = (k << 32) | owner[k]
        q += 1
    for k in range(row_start[i], row_start[i + 1]):
        fent[q] = (k << 32) | nbr[k]
        q += 1


def _grid_for(n: int) -> int:
    return max((n + THREADS - 1) // THREADS, 1)


class DeviceList:
    """The neighbour-list rebuild on the GPU for a :class:`CudaBackend`'s device arrays ``d``.

    Nothing is read back: the bounds and the cell grid stay on the device, the buffers are
    grow-only (:class:`Pool`, the old list's arrays kept for the next), sized by ``cap_cells``
    and ``cap_pairs``, and a rebuild that needs more sets a flag in the status ``d["st"]``,
    which the host reads with the next batch's (``refill``). 15 launches and 3 prefix sums
    (1 launch up to SCAN_BLOCK entries, 3 up to SCAN_BLOCK^2). The new state is plane 0 of new
    double buffers."""

    def __init__(self, sim) -> None:
        self.sim = sim
        self.periodic = cuda.to_device(sim.periodic.astype(np.int64))
        self.pool = Pool()
        self.cap_cells = 1  # set by size_for
        self.cap_pairs = 1
        self.pending: dict[str, Any] = {}  # what a refill needs of the last rebuild

    def size_for(self, x: np.ndarray, npair: int) -> None:
        """Capacities for grains at ``x`` (host) with ``npair`` listed pairs: grown, with 25 %
        headroom, where they are too small."""
        sim = self.sim
        _, _, ncell = cell_grid(sim.box, sim.periodic, sim.list_range, x)
        self.grow(int(np.prod(ncell)) + 1, npair)

    def grow(self, cells: int, pairs: int) -> None:
        if cells > self.cap_cells:
            self.cap_cells = int(1.25 * cells) + 1
        if pairs > self.cap_pairs:
            self.cap_pairs = int(1.25 * pairs) + 16

    def rebuild(self, d: dict, c: dict, ref_label: int) -> None:
        """Rebuild in place of ``d``'s entries (``c``: the constants), all of it queued, at
        the positions of the drift labelled ``ref_label``."""
        sim, n, pool, st = self.sim, self.sim.n, self.pool, d["st"]
        g = _grid_for(n)
        old = (d["row_start"], d["nbr"], d["hist"])  # the transfer's source
        lohi = pool.get("lohi", 6, np.float64)
        _begin_rebuild[1, 1](st, lohi)
        _bounds[g, THREADS](d["x"], lohi)  # before wrapping: open sides use them, not wrapped
        ncap = self.cap_cells
        cgrid, dn = pool.get("cgrid", 6, np.float64), pool.get("ncell", 3)
        _cell_grid[1, 1](lohi, c["Lbox"], self.periodic, sim.list_range, ncap, cgrid, dn, st)
        cell = pool.get("cell", n)
        cell_start, fill = pool.get("cell_start", ncap), pool.get("fill", ncap)
        _zero_two[_grid_for(ncap), THREADS](cell_start, ncap, fill, ncap)
        _wrap_and_cell[g, THREADS](d["x"], d["image"], c["Lbox"], cgrid, dn, cell, cell_start)
        inclusive_scan(cell_start, ncap, pool)
        order = pool.get("order", n)
        _claim_slots[g, THREADS](cell, cell_start, fill, order, n)
        _sort_segments[_grid_for(ncap - 1), THREADS](cell_start, order, ncap - 1)
        new = {"grain2": pool.get("grain2", n, np.float64, N_GRAIN_COLS, planes=2)}
        for k in ("image", "frozen", "tag"):
            src = d[k]
            new[k] = pool.get(k, n, src.dtype, src.shape[1] if src.ndim == 2 else 0)
        new_of_old = pool.get("new_of_old", n)
        cell_sorted = pool.get("cell_sorted", n)
        _permute_grains[g, THREADS](order, cell, d["grain"], d["image"], d["frozen"], d["tag"],
                                    new["grain2"][0], new["image"], new["frozen"], new["tag"],
                                    new_of_old, cell_sorted)  # fmt: skip
        for k, a in new.items():
            pool.swap(k, d[k])
            d[k] = a
        set_plane(d, 0)
        # The skin test's frame (skin.shear_frame), from the layers of cells.
        shear = sim.engine.skin_frame == "shear"
        vsum = pool.get("layer_vsum", MAX_CELLS_PER_SIDE, np.float64)
        count = pool.get("layer_count", MAX_CELLS_PER_SIDE)
        U = pool.get("layer_u", MAX_CELLS_PER_SIDE, np.float64)
        if shear:
            _layer_sums[_grid_for(MAX_CELLS_PER_SIDE), THREADS](d["v"], d["frozen"], cell_start,
                                                              dn, vsum, count)  # fmt: skip
        _frame_profile[1, 1](dn, cgrid, vsum, count, U, c["cst"], st, ref_label, shear)
        _frame_grains[g, THREADS](d["grain"], d["frozen"], U, dn, cgrid, c["cst"], shear)
        # Rows: count, prefix sum, fill (each sorted, its histories zeroed), carry histories.
        row_start = pool.get("row_start", n + 1)
        rl2 = sim.list_range * sim.list_range
        args = (d["x"], d["frozen"], cell_sorted, cell_start, dn, self.periodic, c["Lbox"],
                c["inv_L"], rl2, row_start)  # fmt: skip
        _list_rows[g, THREADS](*args, d["nbr"], d["hist"], 0, st, 0)
        inclusive_scan(row_start, n + 1, pool)
        cap = self.cap_pairs
        self.pending = {"args": args, "old": old, "new_of_old": new_of_old}
        pool.swap("row_start", d["row_start"])  # the old list: the next rebuild's buffers
        d["row_start"] = row_start
        self._fill(d, pool.get("nbr", cap), pool.get("hist2", cap, np.float64, 3, planes=2),
                   swap=True)  # fmt: skip

    def _fill(self, d: dict, nbr, hist2, swap: bool) -> None:
        """The rows into ``nbr``, the histories carried into plane 0 of ``hist2``, the full
        list (or nothing where they do not fit, the flag raised)."""
        p, n, st = self.pending, self.sim.n, d["st"]
        g = _grid_for(n)
        cap = min(nbr.shape[0], hist2.shape[1])
        _list_rows[g, THREADS](*p["args"], nbr, hist2[0], cap, st, 1)
        _transfer_history[g, THREADS](*p["old"], p["new_of_old"], d["row_start"], nbr, hist2[0],
                                      st)  # fmt: skip
        for k, a in (("nbr", nbr), ("hist2", hist2)):
            if swap:
                self.pool.swap(k, d[k])
            d[k] = a
        set_plane(d, 0)
        self.reverse(d, cap)

    def refill(self, d: dict, need: int) -> None:
        """After a rebuild whose ``need`` pairs did not fit (before any step): buffers for them
        with headroom, fresh (the pool's hold the old list, which the transfer reads), and the
        rows filled again from the counts the rebuild made."""
        self.grow(0, need)
        cap = self.cap_pairs
        self.pool.allocations += 2
        _begin_rebuild[1, 1](d["st"], self.pool.get("lohi", 6, np.float64))
        self._fill(d, cuda.device_array(cap, np.int64), cuda.device_array((2, cap, 3)),
                   swap=False)  # fmt: skip

    def reverse(self, d: dict, cap: int) -> None:
        """For each grain j the pairs (i, j), i < j, in increasing pair index, and from them and
        the rows the full list that the step walks (``fstart``, ``fent``): a fixed order, so
        sums do not depend on scheduling. ``cap``: the most pairs there may be."""
        n, pool, st = self.sim.n, self.pool, d["st"]
        g = _grid_for(n)
        rev_start = pool.get("rev_start", n + 1)
        _fill_i64[_grid_for(n + 1), THREADS](rev_start, 0, n + 1)
        cap = max(cap, 1)
        owner = pool.get("owner", cap)
        fill = pool.get("rev_fill", n)
        _count_second[g, THREADS](d["row_start"], d["nbr"], rev_start, owner, fill, st)
        inclusive_scan(rev_start, n + 1, pool)
        rev_pair = pool.get("rev_pair", cap)
        _claim_second[g, THREADS](d["row_start"], d["nbr"], rev_start, fill, rev_pair, st)
        _sort_segments[g, THREADS](rev_start, rev_pair, n)
        fstart = pool.get("fstart", n + 1)
        fent = pool.get("fent", 2 * cap)
        _full_rows[_grid_for(n + 1), THREADS](d["row_start"], d["nbr"], rev_start, rev_pair, owner,
                                              fstart, fent, st)  # fmt: skip
        d.update(rev_start=rev_start, rev_pair=rev_pair, fstart=fstart, fent=fent)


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
_slab_row = cuda.jit(device=True)(deposits.slab_row)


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
def _slab_keys(x, tag, row_start, nbr, Lbox, inv_L, zlo, zhi, r2, start, keys, zmid, rij,
               write):  # fmt: skip
    # Pass 1 (write = 0): each grain's count into start[i + 1]; pass 2: the keys, heights and
    # separations.
    i = cuda.grid(1)
    n = x.shape[0]
    if i >= n:
        return
    if not _slab_row(x[i, 2], zlo, zhi, r2):
        return  # no contact in the slab: its count stays the fill's 0
    k = start[i] if write else 0
    for q in range(row_start[i], row_start[i + 1]):
        j = nbr[q]
        dx, dy, dz = _min_image(x, i, j, Lbox, inv_L)
        if _slab_contact(dx, dy, dz, x[i, 2], zlo, zhi, r2):
            if write:
                a, b = tag[i], tag[j]
                keys[k] = min(a, b) * n + max(a, b)
                zmid[k] = x[i, 2] - 0.5 * dz
                rij[k, 0], rij[k, 1], rij[k, 2] = dx, dy, dz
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
            raise RuntimeError(f"device 'cuda': {NO_GPU}")
        super().__init__(sim)
        self.list = DeviceList(sim)
        self._uploaded = False  # the device copy is the current state
        self._list_on_host = True  # False after a device rebuild, until the next to_host
        self.host_stale = False  # True after a run, until to_host()
        self.npair = 0
        self.batch = 64  # at most this many steps queued per read of the device
        self.interval = 0  # steps between the last two rebuilds (0: none seen yet)
        self.since = 0  # steps since the last rebuild
        # What the host did: reads of the device per batch, step kernels launched (those after
        # a due rebuild return at once: launched, not done), seconds waiting in the reads (a
        # share of the wall time near 1: the device is the bottleneck; near 0: the launches).
        self.reads = 0
        self.launched = 0
        self.wait_s = 0.0

    def _upload(self) -> None:
        sim, g, p = self.sim, self.sim.grains, self.sim.pairs
        grain = np.hstack([getattr(g, k) for k in GRAIN] + [g.u_ref[:, None]])
        self.npair = p.npair
        # Pair arrays of the rebuilds' capacity: they join the pool's rotation at the next one.
        self.list.size_for(g.x, self.npair)
        cap = self.list.cap_pairs
        hist2 = np.zeros((2, cap, 3))
        hist2[0, : self.npair] = p.hist
        nbr = np.zeros(cap, np.int64)
        nbr[: self.npair] = p.nbr
        self.d = {k: cuda.to_device(np.ascontiguousarray(getattr(g, k)))
                  for k in ("frozen", "tag", "image")}  # fmt: skip
        self.d["row_start"] = cuda.to_device(p.row_start)
        self.d["nbr"] = cuda.to_device(nbr)
        grain2 = np.stack([grain, grain])
        self.d.update(grain2=cuda.to_device(grain2), hist2=cuda.to_device(hist2))
        set_plane(self.d, 0)
        status = np.zeros(6, np.int64)
        status[ST_DUE], status[ST_NPAIR] = NO_REBUILD, self.npair
        self.d["st"] = cuda.to_device(status)
        self.list.reverse(self.d, cap)
        sp = sim.space
        cst = np.concatenate([sp.Lbox, sp.inv_L, sim.params, sim.gravity,
                              [sim.engine.skin, sim.reach], p.frame])  # fmt: skip
        assert sim.params.shape == (NPARAM,) and cst.shape == (N_CST,)
        self.cst = cuda.to_device(cst)
        # Views for the samplers and the rebuild, which take the arrays one by one.
        self.c = {"Lbox": self.cst[C_LBOX : C_LBOX + 3], "inv_L": self.cst[C_INVL : C_INVL + 3],
                  "params": self.cst[C_PARAMS:C_G], "g": self.cst[C_G : C_G + 3],
                  "cst": self.cst}  # fmt: skip
        self._list_on_host = True
        self._uploaded = True
        self._step_kernel = None  # specialized for these arrays' types at the first step
        self.max_registers = 0  # a cap on the step kernel's registers (step_kernel); 0: none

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
        hist = d["hist"][:p].copy_to_host() if p else np.zeros((0, 3))
        if self._list_on_host:
            sim.pairs.hist = hist
            sim.pairs.history_changed()  # should the CPU take over
        else:  # the device renumbered and rebuilt: bring all of it back
            for k in ("frozen", "tag", "image"):
                setattr(g, k, d[k].copy_to_host())
            g.x_ref = np.ascontiguousarray(grain[:, G_XREF : G_XREF + 3])
            g.u_ref = np.ascontiguousarray(grain[:, G_UREF])
            nbr = d["nbr"][:p].copy_to_host() if p else np.zeros(0, np.int64)
            frame = self.cst[C_SHEAR : C_BASE + 1].copy_to_host()
            sim.pairs = pair_list(g.x, d["row_start"].copy_to_host(), nbr, hist, sim.space,
                                  frame)  # fmt: skip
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

    def slab_contacts(self, zlo: float, zhi: float, r2: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        self.ensure_uploaded()
        d, c, n = self.d, self.c, self.sim.n
        g = _grid_for(n)
        start = cuda.device_array(n + 1, np.int64)
        _fill_i64[_grid_for(n + 1), THREADS](start, 0, n + 1)
        args = (d["x"], d["tag"], d["row_start"], d["nbr"], c["Lbox"], c["inv_L"], zlo, zhi, r2,
                start)  # fmt: skip
        keys, zmid = cuda.device_array(1, np.int64), cuda.device_array(1)
        rij = cuda.device_array((1, 3))
        _slab_keys[g, THREADS](*args, keys, zmid, rij, 0)
        inclusive_scan(start, n + 1)
        total = int(start[n : n + 1].copy_to_host()[0])
        if total == 0:
            return np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3))
        keys, zmid = cuda.device_array(total, np.int64), cuda.device_array(total)
        rij = cuda.device_array((total, 3))
        _slab_keys[g, THREADS](*args, keys, zmid, rij, 1)
        return keys.copy_to_host(), zmid.copy_to_host(), rij.copy_to_host()

    def _device_rebuild(self, ref_label: int) -> None:
        self.list.rebuild(self.d, self.c, ref_label)
        self.sim.n_rebuilds += 1
        self.sim.ref_step = self.sim.step + 1  # the drifted positions of the step after
        self._list_on_host = False
        self.interval, self.since = self.since, 0

    def advance(self, steps: int) -> None:
        """``steps`` velocity-Verlet steps, the same scheme as ``cpu.advance``, queued a batch at
        a time (:func:`next_batch`): one read of the device (the status ``st``) per batch, and
        one after a run's last rebuild."""
        if steps <= 0:
            return
        self.ensure_uploaded()
        d, sim = self.d, self.sim
        grid = _grid_for(sim.n)
        # Labels count from the run's first step; the first drift is step -1's, at positions
        # sim.step - sim.ref_step drifts after the list's: the list's label is one less.
        _set_status[1, 1](d["st"], ST_REF, -2 - (sim.step - sim.ref_step))
        _kick_drift[grid, THREADS](d["grain"], d["frozen"], self.cst, -1, d["st"])
        done = queued = 0
        rebuilt = refilled = False
        while True:
            t0 = time.perf_counter()
            st = d["st"].copy_to_host()
            self.wait_s += time.perf_counter() - t0
            self.reads += 1
            due = int(st[ST_DUE])
            if due == REBUILD_FAILED:  # the new list did not fit: no step after it ran
                if refilled:
                    raise RuntimeError(f"device rebuild: {st[ST_NEED_PAIRS]} pairs did not fit "
                                       f"in {self.list.cap_pairs} after a refill")  # fmt: skip
                self.npair = int(st[ST_NEED_PAIRS])
                self.list.refill(d, self.npair)
                reached = done
            else:
                self.npair = int(st[ST_NPAIR])
                # Steps done: the batch, or those up to the drift that asked for a rebuild.
                reached = done + queued if due == NO_REBUILD else due + 1
            if st[ST_FLAGS] & FLAG_CELLS:  # the last grid was coarsened: more cells next time
                self.list.grow(int(st[ST_NEED_CELLS]), 0)
            sim.step += reached - done
            self.since += reached - done
            set_plane(d, (d["plane"] + reached - done) % 2)  # each step flips the plane
            done = reached
            refilled = due == REBUILD_FAILED
            rebuilt = due not in (NO_REBUILD, REBUILD_FAILED)
            if rebuilt:
                self._device_rebuild(due)
            if done >= steps and not rebuilt:  # (after a rebuild, a read of how it went)
                break
            queued = min(next_batch(self.batch, self.interval, self.since), steps - done)
            s = d["plane"]
            for k in range(done, done + queued):
                mode = GATHER_HALF_KICK if k == steps - 1 else GATHER_KICK_DRIFT
                args = (d["grain2"], d["frozen"], d["fstart"], d["fent"], d["hist2"], self.cst, s,
                        mode, k, d["st"])  # fmt: skip
                if self._step_kernel is None:
                    self._step_kernel = _specialized(step_kernel(self.max_registers),
                                                     args)[grid, THREADS]  # fmt: skip
                self._step_kernel(*args)
                s = 1 - s
            self.launched += queued
        self.host_stale = True


@functools.cache
def step_kernel(max_registers: int = 0):
    """The step kernel, compiled with at most ``max_registers`` registers a thread where that
    is above 0: ptxas spills the rest to local memory, and more threads fit an SM (118
    registers leave an sm_90 SM a quarter full at 128 threads a block;
    ``benchmarks/gpu_compile.py`` prints the spills, ``gpu_check.py`` times the caps). The
    simulator has no registers: the kernel itself."""
    if max_registers <= 0 or numba.config.ENABLE_CUDASIM:
        return _step
    return cuda.jit(max_registers=max_registers)(_step.py_func)


def _specialized(kernel, args):
    """``kernel`` compiled for the types of ``args``: its launches skip the typing of every
    argument (numba's dispatcher does that at each launch of a kernel compiled lazily). The
    arrays' types stay those of the upload: the rebuild's buffers have the same dtype and
    layout."""
    try:
        return kernel.specialize(*args)
    except Exception as err:  # a numba-cuda without it: the same kernel, typed per launch
        warnings.warn(f"cuda: the step kernel is not specialized ({err!r}); each launch types "
                      "its arguments", RuntimeWarning, stacklevel=2)  # fmt: skip
        return kernel


def next_batch(most: int, interval: int, since: int) -> int:
    """Steps to queue before the next read of the device, at most ``most``, ``since`` steps
    after the last rebuild, ``interval`` steps having passed between the two before it (0: not
    known). A step queued after the one that makes a rebuild due is launched for nothing (a few
    microseconds of the host each), a read costs a wait on the device: while rebuilds come
    less often than ``most`` steps apart, one read per ``most`` steps; where they come more
    often, the batch ends where the next is expected, and past that grows by half of the steps
    since the rebuild per read, back to ``most``."""
    if interval <= 0 or interval >= most:
        return most
    if since < interval:
        return interval - since
    return min(most, max(1, since // 2))
