"""The profile sampler's loops on the GPU (numba-cuda): the same sums as ``measure._grain_sums``
and ``measure._contact_sums`` over the device state of a :class:`~chuteflow.engine.cuda.
CudaEngine`, so that sampling a GPU run copies no grain data to the host (only the window's
bin sums, when it closes); the contact-lifetime sampler finds its slab's contacts here too and
copies back only their keys.

The per-grain and per-pair terms are the CPU's (the slab volume and the contact law are the same
plain functions); they are added to the bins with atomics, so GPU profiles agree with the CPU's
to round-off but are not bit-reproducible from run to run (the trajectory itself is).
"""

from __future__ import annotations

import math

import numpy as np
from numba import cuda

from .engine.cuda import (
    THREADS,
    _fill_i64,
    _grid_for,
    _min_image,
    _range2,
    contact_ij_gpu,
    inclusive_scan,
)
from .measure import (
    CON,
    KIN,
    MASS,
    MOM,
    NACC,
    NCEN,
    NCON,
    R,
    branch_share,
    slab_contact,
    slab_volume,
)

_slab_volume_gpu = cuda.jit(device=True)(slab_volume)
_branch_share_gpu = cuda.jit(device=True)(branch_share)
_slab_contact_gpu = cuda.jit(device=True)(slab_contact)


@cuda.jit
def _grain_sums_gpu(x, v, frozen, dz, nbins, acc):
    i = cuda.grid(1)
    if i >= x.shape[0] or frozen[i]:
        return
    vsph = math.pi / 6.0
    zc = x[i, 2]
    b0 = max(int(math.floor((zc - R) / dz)), 0)
    b1 = min(int(math.floor((zc + R) / dz)), nbins - 1)
    for b in range(b0, b1 + 1):
        frac = _slab_volume_gpu(zc, b * dz, (b + 1) * dz) / vsph
        if frac <= 0.0:
            continue
        cuda.atomic.add(acc, (b, MASS), frac)
        for a in range(3):
            cuda.atomic.add(acc, (b, MOM + a), frac * v[i, a])
        # The kinetic tensor's six components in measure.KIN_IDX order: xx yy zz xy xz yz.
        cuda.atomic.add(acc, (b, KIN + 0), frac * v[i, 0] * v[i, 0])
        cuda.atomic.add(acc, (b, KIN + 1), frac * v[i, 1] * v[i, 1])
        cuda.atomic.add(acc, (b, KIN + 2), frac * v[i, 2] * v[i, 2])
        cuda.atomic.add(acc, (b, KIN + 3), frac * v[i, 0] * v[i, 1])
        cuda.atomic.add(acc, (b, KIN + 4), frac * v[i, 0] * v[i, 2])
        cuda.atomic.add(acc, (b, KIN + 5), frac * v[i, 1] * v[i, 2])
    bc = int(math.floor(zc / dz))
    if 0 <= bc < nbins:
        cuda.atomic.add(acc, (bc, NCEN), 1.0)


@cuda.jit
def _contact_sums_gpu(x, v, w, frozen, row_start, nbr, hist, Lbox, inv_L, params, dz, nbins,
                      acc):  # fmt: skip
    i = cuda.grid(1)
    if i >= x.shape[0]:
        return
    rcut2 = _range2(params[5], params[7])
    for k in range(row_start[i], row_start[i + 1]):
        j = nbr[k]
        dx, dy, dzz = _min_image(x, i, j, Lbox, inv_L)
        rsq = dx * dx + dy * dy + dzz * dzz
        if rsq >= rcut2:
            continue
        res = contact_ij_gpu(i, j, k, dx, dy, dzz, v, w, frozen, hist, params, 0.0)
        zi = x[i, 2]
        zj = zi - dzz
        lo = min(zi, zj)
        hi = max(zi, zj)
        if rsq < 1.0:
            bc = int(math.floor(zi / dz))
            if 0 <= bc < nbins:
                cuda.atomic.add(acc, (bc, NCON), 1.0)
            bc = int(math.floor(zj / dz))
            if 0 <= bc < nbins:
                cuda.atomic.add(acc, (bc, NCON), 1.0)
        b0 = max(int(math.floor(lo / dz)), 0)
        b1 = min(int(math.floor(hi / dz)), nbins - 1)
        for b in range(b0, b1 + 1):
            frac = _branch_share_gpu(lo, hi, b, dz, b0, b1)
            if frac <= 0.0:
                continue
            for q in range(3):
                cuda.atomic.add(acc, (b, CON + q), frac * dx * res[q])
                cuda.atomic.add(acc, (b, CON + 3 + q), frac * dy * res[q])
                cuda.atomic.add(acc, (b, CON + 6 + q), frac * dzz * res[q])


def add_profile_sums(eng, dz: float, nbins: int, dacc=None):
    """Add one sample of the engine's device state to the device sums ``dacc`` (made when
    None); returns them."""
    eng.ensure_uploaded()
    if dacc is None:
        dacc = cuda.to_device(np.zeros((nbins, NACC)))
    d, c, g = eng.d, eng.c, _grid_for(eng.sim.n)
    _grain_sums_gpu[g, THREADS](d["x"], d["v"], d["frozen"], dz, nbins, dacc)
    _contact_sums_gpu[g, THREADS](d["x"], d["v"], d["w"], d["frozen"], d["row_start"],
                                  d["nbr"], d["hist"], c["Lbox"], c["inv_L"], c["params"], dz,
                                  nbins, dacc)  # fmt: skip
    return dacc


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
        if _slab_contact_gpu(dx, dy, dz, x[i, 2], zlo, zhi, r2):
            if write:
                a, b = tag[i], tag[j]
                keys[k] = min(a, b) * n + max(a, b)
            k += 1
    if not write:
        start[i + 1] = k


def slab_contact_keys(eng, zlo: float, zhi: float, r2: float) -> np.ndarray:
    """``measure._slab_contact_keys`` on the device state; returns the keys (host, unsorted)."""
    eng.ensure_uploaded()
    d, c, n = eng.d, eng.c, eng.sim.n
    g = _grid_for(n)
    start = cuda.device_array(n + 1, np.int64)
    _fill_i64[_grid_for(n + 1), THREADS](start, 0, n + 1)
    args = (d["x"], d["tag"], d["row_start"], d["nbr"], c["Lbox"], c["inv_L"], zlo, zhi, r2, start)
    keys = cuda.device_array(1, np.int64)
    _slab_keys[g, THREADS](*args, keys, 0)
    inclusive_scan(start, n + 1)
    total = int(start[n : n + 1].copy_to_host()[0])
    if total == 0:
        return np.zeros(0, np.int64)
    keys = cuda.device_array(total, np.int64)
    _slab_keys[g, THREADS](*args, keys, 1)
    return keys.copy_to_host()
