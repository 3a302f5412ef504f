"""Cell-sorted half Verlet list with contact history carried across rebuilds (SPEC §4), CPU.

At each rebuild the grains are renumbered in cell order (a stable counting sort), so that grains
close in space are close in memory. The list is a half list in CSR form: row ``i`` holds the
neighbours ``j > i`` within ``d + rc + skin`` (frozen-frozen pairs are left out). A transposed
index (``rev_start``, ``rev_pair``) lets each grain gather the forces of the pairs where it is the
second member, so forces are summed without atomics and in a fixed order: results do not depend
on the number of threads.

Periodic sides use the minimum image through ``Lbox`` and ``inv_L`` (both 0 on an open side),
so that positions may drift out of the box between rebuilds and histories survive wrapping.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

MAX_CELLS_PER_SIDE = 4096


@njit(cache=True)
def cell_sort(x, lo, inv_cs, ncell):
    """Cell of each grain and a stable order that sorts grains by cell.

    Returns ``(order, cell_start, cell_sorted)``: ``x[order]`` is in cell order, grains of cell
    ``c`` are ``cell_start[c]:cell_start[c+1]`` of that order, ``cell_sorted[k]`` is the cell of
    the k-th sorted grain. Cells are clamped at open sides (correct, only slower, for strays).
    """
    n = x.shape[0]
    nx, ny, nz = ncell[0], ncell[1], ncell[2]
    cell = np.empty(n, np.int64)
    for i in range(n):
        cx = int(np.floor((x[i, 0] - lo[0]) * inv_cs[0]))
        cy = int(np.floor((x[i, 1] - lo[1]) * inv_cs[1]))
        cz = int(np.floor((x[i, 2] - lo[2]) * inv_cs[2]))
        cx = min(max(cx, 0), nx - 1)
        cy = min(max(cy, 0), ny - 1)
        cz = min(max(cz, 0), nz - 1)
        cell[i] = (cz * ny + cy) * nx + cx
    ntot = nx * ny * nz
    cell_start = np.zeros(ntot + 1, np.int64)
    for i in range(n):
        cell_start[cell[i] + 1] += 1
    for c in range(ntot):
        cell_start[c + 1] += cell_start[c]
    fill = cell_start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        c = cell[i]
        order[fill[c]] = i
        fill[c] += 1
    cell_sorted = cell[order]
    return order, cell_start, cell_sorted


@njit(parallel=True, cache=True)
def _scan_pairs(x, frozen, cell_sorted, cell_start, ncell, periodic, Lbox, inv_L, rlist2,
                row_start, nbr, count_only):  # fmt: skip
    n = x.shape[0]
    nx, ny, nz = ncell[0], ncell[1], ncell[2]
    counts = np.zeros(n, np.int64)
    for i in prange(n):
        c = cell_sorted[i]
        cx = c % nx
        cy = (c // nx) % ny
        cz = c // (nx * ny)
        k = 0
        base = 0 if count_only else row_start[i]
        for ddz in range(-1, 2):
            z = cz + ddz
            if z < 0 or z >= nz:
                if periodic[2]:
                    z = (z + nz) % nz
                else:
                    continue
            for ddy in range(-1, 2):
                y = cy + ddy
                if y < 0 or y >= ny:
                    if periodic[1]:
                        y = (y + ny) % ny
                    else:
                        continue
                for ddx in range(-1, 2):
                    xx = cx + ddx
                    if xx < 0 or xx >= nx:
                        if periodic[0]:
                            xx = (xx + nx) % nx
                        else:
                            continue
                    cc = (z * ny + y) * nx + xx
                    for j in range(cell_start[cc], cell_start[cc + 1]):
                        if j <= i or (frozen[i] and frozen[j]):
                            continue
                        dx = x[i, 0] - x[j, 0]
                        dy = x[i, 1] - x[j, 1]
                        dz = x[i, 2] - x[j, 2]
                        dx -= Lbox[0] * np.rint(dx * inv_L[0])
                        dy -= Lbox[1] * np.rint(dy * inv_L[1])
                        dz -= Lbox[2] * np.rint(dz * inv_L[2])
                        if dx * dx + dy * dy + dz * dz < rlist2:
                            if not count_only:
                                nbr[base + k] = j
                            k += 1
        counts[i] = k
    return counts


@njit(parallel=True, cache=True)
def _sort_rows(row_start, nbr):
    # Ascending j within each row: the order no longer depends on the cell stencil.
    for i in prange(row_start.shape[0] - 1):
        a, b = row_start[i], row_start[i + 1]
        nbr[a:b] = np.sort(nbr[a:b])


@njit(cache=True)
def _reverse(n, row_start, nbr):
    # For each grain j, the pairs (i, j) with i < j, in increasing i: a fixed summation order.
    rev_start = np.zeros(n + 1, np.int64)
    for k in range(nbr.shape[0]):
        rev_start[nbr[k] + 1] += 1
    for j in range(n):
        rev_start[j + 1] += rev_start[j]
    fill = rev_start[:-1].copy()
    rev_pair = np.empty(nbr.shape[0], np.int64)
    for i in range(n):
        for k in range(row_start[i], row_start[i + 1]):
            j = nbr[k]
            rev_pair[fill[j]] = k
            fill[j] += 1
    return rev_start, rev_pair


def build_list(x, frozen, cell_sorted, cell_start, ncell, periodic, Lbox, inv_L, rlist):
    """Half neighbour list of cell-sorted grains: ``(row_start, nbr, rev_start, rev_pair)``."""
    n = x.shape[0]
    dummy_rs = np.zeros(1, np.int64)
    dummy_nbr = np.zeros(1, np.int64)
    counts = _scan_pairs(x, frozen, cell_sorted, cell_start, ncell, periodic, Lbox, inv_L,
                         rlist * rlist, dummy_rs, dummy_nbr, True)  # fmt: skip
    row_start = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=row_start[1:])
    nbr = np.empty(row_start[-1], np.int64)
    _scan_pairs(x, frozen, cell_sorted, cell_start, ncell, periodic, Lbox, inv_L,
                rlist * rlist, row_start, nbr, False)  # fmt: skip
    _sort_rows(row_start, nbr)
    rev_start, rev_pair = _reverse(n, row_start, nbr)
    return row_start, nbr, rev_start, rev_pair


@njit(parallel=True, cache=True)
def transfer_history(old_row_start, old_nbr, old_hist, new_of_old, row_start, nbr, hist):
    """Carry each open contact's tangential displacement from the old list to the new one.

    ``new_of_old[a]`` is the new index of the grain that had index ``a``. A pair whose members
    swap order gets the negated displacement (u_t is defined for r_i - r_j).
    """
    hist[:] = 0.0
    for oi in prange(old_row_start.shape[0] - 1):
        for k in range(old_row_start[oi], old_row_start[oi + 1]):
            if old_hist[k, 0] == 0.0 and old_hist[k, 1] == 0.0 and old_hist[k, 2] == 0.0:
                continue
            a = new_of_old[oi]
            b = new_of_old[old_nbr[k]]
            s = 1.0
            if a > b:
                a, b = b, a
                s = -1.0
            for kk in range(row_start[a], row_start[a + 1]):
                if nbr[kk] == b:
                    hist[kk, 0] = s * old_hist[k, 0]
                    hist[kk, 1] = s * old_hist[k, 1]
                    hist[kk, 2] = s * old_hist[k, 2]
                    break
