"""Cell-sorted half Verlet list with contact history carried across rebuilds (SPEC §4), CPU.

At each rebuild the grains are renumbered in cell order (a stable counting sort), so that grains
close in space are close in memory. The list is a half list in CSR form: row ``i`` holds the
neighbours ``j > i`` within ``d + rc + skin`` (frozen-frozen pairs are left out). The grains are
split into chunks whose rows reach only themselves and the next chunk (a function of the list
only), so that threads sum forces without atomics or per-thread copies to add up, in a fixed
order (``reach_chunks``, ``cpu.pair_pass``).

Periodic sides use the minimum image through ``Lbox`` and ``inv_L`` (both 0 on an open side),
so that positions may drift out of the box between rebuilds and histories survive wrapping.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .skin import FIXED_FRAME, shear_frame
from .space import Space, min_image
from .state import Grains, PairList, touch_flags

MAX_CELLS_PER_SIDE = 4096
MAX_TOTAL_CELLS = 1 << 23


def cell_grid_into(box, periodic, cs, lohi, most, cgrid, ncell):
    """The cell grid for cells of side >= ``cs`` (the list range) into ``cgrid`` = lo (3) |
    inv_cs (3) and ``ncell`` (3): periodic sides split the box; open sides span the grains
    (``lohi`` = min (3) | max (3) per axis), with at most MAX_CELLS_PER_SIDE cells, and the
    open side with most cells halved while there are more than ``most`` in all (stray grains).
    Plain: compiled here and in ``cuda.py``, so that both backends renumber the grains alike."""
    for a in range(3):
        if periodic[a]:
            ncell[a] = int(box[a] // cs)
            cgrid[a] = 0.0
            cgrid[3 + a] = ncell[a] / box[a]
        else:
            cgrid[a] = lohi[a] - 1e-9
            ncell[a] = min(int((lohi[3 + a] - cgrid[a]) // cs) + 1, MAX_CELLS_PER_SIDE)
            cgrid[3 + a] = 1.0 / cs
    while ncell[0] * ncell[1] * ncell[2] > most:
        top = -1
        for a in range(3):
            if not periodic[a] and (top < 0 or ncell[a] > ncell[top]):
                top = a
        if top < 0 or ncell[top] == 1:
            break
        ncell[top] = max(ncell[top] // 2, 1)


_cell_grid_into = njit(cache=True)(cell_grid_into)


@njit(cache=True)
def bounds(x):
    """The grains' lowest (3) and highest (3) coordinate per axis, as one array (6,) [d].
    Compiled: numpy's min and max along the first axis of an (N, 3) array took a sixth of a
    rebuild."""
    lohi = np.empty(6)
    for a in range(3):
        lohi[a] = np.inf
        lohi[3 + a] = -np.inf
    for i in range(x.shape[0]):
        for a in range(3):
            lohi[a] = min(lohi[a], x[i, a])
            lohi[3 + a] = max(lohi[3 + a], x[i, a])
    return lohi


def cell_grid(box, periodic, cs: float, x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cell grid ``(lo, inv_cs, ncell)`` of :func:`cell_grid_into` for grains at ``x``
    (N, 3) [d], at most MAX_TOTAL_CELLS cells."""
    cgrid = np.zeros(6)
    ncell = np.ones(3, np.int64)
    _cell_grid_into(np.asarray(box, np.float64), np.asarray(periodic, np.bool_), float(cs),
                    bounds(np.ascontiguousarray(x, np.float64)), MAX_TOTAL_CELLS, cgrid,
                    ncell)  # fmt: skip
    return cgrid[:3].copy(), cgrid[3:].copy(), ncell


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


def make_scan_run(min_image):
    """The row scan of one run of cells for a backend's ``min_image``: one source for the CPU
    (``_scan_pairs``) and the GPU (``cuda._list_rows``)."""

    def scan_run(i, ja, jb, x, frozen, Lbox, inv_L, rlist2, out, base, k, cap):
        """Grains ja..jb-1 (a contiguous run of cells) against grain i: each j > i within the
        list range (frozen-frozen pairs left out) goes to ``out[base + k]`` while k < cap, and
        is counted either way; returns the new count."""
        for j in range(max(ja, i + 1), jb):
            if frozen[i] and frozen[j]:
                continue
            dx, dy, dz = min_image(x, i, j, Lbox, inv_L)
            if dx * dx + dy * dy + dz * dz < rlist2:
                if k < cap:
                    out[base + k] = j
                k += 1
        return k

    return scan_run


_scan_run = njit(cache=True, inline="always", error_model="numpy")(make_scan_run(min_image))


def cell_of(c, ncell):
    """Cell c's coordinates ``(cx, cy, cz)`` on the grid ``ncell`` (x fastest). Taken once
    per grain, not per run of cells: 64-bit divisions cost tens of cycles, and with them in
    ``cell_run`` the list scan took twice as long. Plain, as ``cell_run``."""
    nxy = ncell[0] * ncell[1]
    cxy = c % nxy
    return cxy % ncell[0], cxy // ncell[0], c // nxy


def cell_run(cx, cy, cz, r, cell_start, ncell, periodic):
    """Grains ``ja:jb`` of the r-th (0..17) run of cells that can hold the neighbours of a
    grain in cell (cx, cy, cz) (``cell_of``; plain: compiled here for the CPU and in
    ``cuda.py`` for the GPU).

    Cells are numbered x fastest, so the three cells cx-1..cx+1 of one (y, z) row are one
    contiguous run of grains; a periodic x side that wraps adds a second run of one cell (odd r).
    Nine rows (dy, dz in -1..1), two parts each; empty runs are (0, 0). Lower cells hold only
    j < i, which the caller excludes.
    """
    nx, ny, nz = ncell[0], ncell[1], ncell[2]
    z = cz + r // 6 - 1
    y = cy + (r // 2) % 3 - 1
    part = r % 2
    if z < 0 or z >= nz:
        if not periodic[2]:
            return 0, 0
        z = (z + nz) % nz
    if y < 0 or y >= ny:
        if not periodic[1]:
            return 0, 0
        y = (y + ny) % ny
    row = (z * ny + y) * nx
    lo = cx - 1
    hi = cx + 1
    if periodic[0] and nx >= 3:
        if lo < 0:  # run [0, 1] plus the wrapped cell nx-1
            if part == 1:
                return cell_start[row + nx - 1], cell_start[row + nx]
            lo = 0
        elif hi >= nx:  # run [nx-2, nx-1] plus the wrapped cell 0
            if part == 1:
                return cell_start[row], cell_start[row + 1]
            hi = nx - 1
        elif part == 1:
            return 0, 0
    else:
        if part == 1:
            return 0, 0
        lo = max(lo, 0)
        hi = min(hi, nx - 1)
    return cell_start[row + lo], cell_start[row + hi + 1]


_cell_of = njit(cache=True, inline="always")(cell_of)
_cell_run = njit(cache=True, inline="always")(cell_run)
N_RUNS = 18


def first_run(periodic):
    """The first run of cells (``cell_run``'s r) a grain's row scans: with z open, the six runs
    of the layer below hold only lower cells, so only j < i, and are skipped. Plain, as
    ``cell_run``."""
    return 0 if periodic[2] else 6


_first_run = njit(cache=True, inline="always")(first_run)


@njit(parallel=True, cache=True, error_model="numpy")
def _scan_pairs(x, frozen, cell_sorted, cell_start, ncell, periodic, Lbox, inv_L, rlist2,
                out):  # fmt: skip
    """Each grain's half-list row into ``out[i, :count]`` (unsorted); returns the counts."""
    n = x.shape[0]
    counts = np.zeros(n, np.int64)
    for i in prange(n):
        k = 0
        row = out[i]
        cx, cy, cz = _cell_of(cell_sorted[i], ncell)
        for r in range(_first_run(periodic), N_RUNS):
            ja, jb = _cell_run(cx, cy, cz, r, cell_start, ncell, periodic)
            k = _scan_run(i, ja, jb, x, frozen, Lbox, inv_L, rlist2, row, 0, k, row.shape[0])
        counts[i] = k
    return counts


@njit(parallel=True, cache=True, error_model="numpy")
def _permute(a, order):
    out = np.empty_like(a)
    for i in prange(order.shape[0]):
        for m in range(a.shape[1]):
            out[i, m] = a[order[i], m]
    return out


def permute(a: np.ndarray, order: np.ndarray) -> np.ndarray:
    """``a[order]`` along the first axis, in parallel (for the per-grain arrays)."""
    return _permute(a.reshape(a.shape[0], -1), order).reshape(a.shape)


def sort_segment(vals, a, b):
    """vals[a:b] sorted ascending in place (insertion sort: list rows are short). Plain:
    compiled here and in ``cuda.py``, so that both backends' rows come out in the same order."""
    for p in range(a + 1, b):
        key = vals[p]
        q = p - 1
        while q >= a and vals[q] > key:
            vals[q + 1] = vals[q]
            q -= 1
        vals[q + 1] = key


_sort_segment = njit(cache=True, inline="always")(sort_segment)


@njit(parallel=True, cache=True, error_model="numpy")
def _compact(out, row_start, nbr):
    # Rows from the scratch into CSR, each sorted ascending in j.
    for i in prange(row_start.shape[0] - 1):
        a, b = row_start[i], row_start[i + 1]
        for p in range(a, b):
            nbr[p] = out[i, p - a]
        _sort_segment(nbr, a, b)


@njit(cache=True)
def _chain(n, reach, b1, out):
    # Chunk starts 0, b1, then start[c+2] = reach[start[c+1]] + 1; returns the count of starts.
    out[0] = 0
    out[1] = b1
    m = 2
    while out[m - 1] < n:
        out[m] = min(max(reach[out[m - 1]] + 1, out[m - 1] + 1), n)
        m += 1
    return m


@njit(cache=True)
def reach_chunks(n, row_start, nbr):
    """Chunks of consecutive grains whose rows (j > i) write forces only to the chunk itself
    and the next one, so that with two accumulators per grain (own chunk, chunk before) every
    accumulator has one writer (``cpu.pair_pass``): any number of threads, no atomics, no
    per-thread copies of the forces to add up. Built from the list alone (not the thread
    count), so the sums are the same for any number of threads.

    ``reach[b]`` = the highest grain written by the rows of grains < b. The chain
    ``start[c+2] = reach[start[c+1]] + 1`` enforces the rule; of the first boundaries within
    the longest reach ahead, the one whose chain has the lightest heaviest chunk (in pairs) is taken
    -- in cell order the chain then keeps to z-layer starts, one layer of cells per chunk.
    """
    reach = np.empty(n + 1, np.int64)
    reach[0] = -1
    for i in range(n):
        m = i
        for k in range(row_start[i], row_start[i + 1]):
            if nbr[k] > m:
                m = nbr[k]
        reach[i + 1] = max(reach[i], m)
    if n <= 1:
        return np.array([0, n], np.int64)
    out = np.empty(n + 2, np.int64)
    ahead = 1  # the longest reach ahead of any boundary: where the first one may lie
    for b in range(1, n + 1):
        ahead = max(ahead, reach[b] + 1 - b)
    best, b_best = row_start[n] + 1, n
    for b1 in range(1, min(ahead, n) + 1):
        m = _chain(n, reach, b1, out)
        heaviest = 0
        for c in range(m - 1):
            heaviest = max(heaviest, row_start[out[c + 1]] - row_start[out[c]])
        if heaviest < best:
            best, b_best = heaviest, b1
    m = _chain(n, reach, b_best, out)
    return out[:m].copy()


@njit(parallel=True, cache=True, error_model="numpy")
def wrapped_rows(x, row_start, nbr, Lbox, inv_L):
    """1 for each row with a pair that needs a periodic image, else 0 (uint8).

    Positions are wrapped only at rebuilds and listed pairs stay within a few diameters of
    each other, so a pair's image is fixed until the next rebuild: rows far from the
    periodic faces (most of them) can skip the minimum image (``cpu.pair_pass``)."""
    n = row_start.shape[0] - 1
    out = np.zeros(n, np.uint8)
    for i in prange(n):
        for k in range(row_start[i], row_start[i + 1]):
            j = nbr[k]
            for a in range(3):
                if np.rint((x[i, a] - x[j, a]) * inv_L[a]) != 0.0:
                    out[i] = 1
    return out


def build_list(x, frozen, cell_sorted, cell_start, ncell, periodic, Lbox, inv_L, rlist,
               scratch=None):  # fmt: skip
    """Half neighbour list of cell-sorted grains: ``(row_start, nbr, scratch)``.

    One scan writes rows into ``scratch`` (N x capacity, reused between calls); a row longer
    than the capacity makes a larger scratch and a second scan.
    """
    n = x.shape[0]
    if scratch is None or scratch.shape[0] < n:
        scratch = np.empty((n, 24), np.int64)
    out = scratch[:n]
    counts = _scan_pairs(x, frozen, cell_sorted, cell_start, ncell, periodic, Lbox, inv_L,
                         rlist * rlist, out)  # fmt: skip
    cmax = int(counts.max()) if n else 0
    if cmax > out.shape[1]:
        scratch = np.empty((n, cmax + 8), np.int64)
        out = scratch
        counts = _scan_pairs(x, frozen, cell_sorted, cell_start, ncell, periodic, Lbox, inv_L,
                             rlist * rlist, out)  # fmt: skip
    row_start = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=row_start[1:])
    nbr = np.empty(row_start[-1], np.int64)
    _compact(out, row_start, nbr)
    return row_start, nbr, scratch


def carry_history(oi, k, old_nbr, old_hist, new_of_old, row_start, nbr, hist):
    """Old pair k (row oi) to its slot in the new list, if it has a displacement. A pair whose
    members swap order gets the negated displacement (u_t is defined for r_i - r_j). Plain:
    compiled here and in ``cuda.py``."""
    if old_hist[k, 0] == 0.0 and old_hist[k, 1] == 0.0 and old_hist[k, 2] == 0.0:
        return
    a = new_of_old[oi]
    b = new_of_old[old_nbr[k]]
    sgn = 1.0
    if a > b:
        a, b = b, a
        sgn = -1.0
    for kk in range(row_start[a], row_start[a + 1]):
        if nbr[kk] == b:
            hist[kk, 0] = sgn * old_hist[k, 0]
            hist[kk, 1] = sgn * old_hist[k, 1]
            hist[kk, 2] = sgn * old_hist[k, 2]
            return


_carry_history = njit(cache=True, inline="always")(carry_history)


@njit(parallel=True, cache=True, error_model="numpy")
def transfer_history(old_row_start, old_nbr, old_hist, new_of_old, row_start, nbr, hist):
    """Carry each open contact's tangential displacement from the old list to the new one.

    ``new_of_old[a]`` is the new index of the grain that had index ``a``. A pair whose members
    swap order gets the negated displacement (u_t is defined for r_i - r_j).
    """
    hist[:] = 0.0
    for oi in prange(old_row_start.shape[0] - 1):
        for k in range(old_row_start[oi], old_row_start[oi + 1]):
            _carry_history(oi, k, old_nbr, old_hist, new_of_old, row_start, nbr, hist)


def pair_list(x: np.ndarray, row_start: np.ndarray, nbr: np.ndarray, hist: np.ndarray,
              space: Space, frame: np.ndarray = FIXED_FRAME) -> PairList:  # fmt: skip
    """A list (and its histories) for positions ``x``, with its derived arrays and the skin
    test's ``frame`` (``skin.shear_frame``; zeros: the plain test)."""
    row_start = np.ascontiguousarray(row_start, dtype=np.int64)
    nbr = np.ascontiguousarray(nbr, dtype=np.int64)
    hist = np.ascontiguousarray(hist, dtype=np.float64)
    return PairList(row_start=row_start, nbr=nbr, hist=hist, touch=touch_flags(hist),
                    wrap=wrapped_rows(x, row_start, nbr, space.Lbox, space.inv_L),
                    chunk_start=reach_chunks(x.shape[0], row_start, nbr),
                    frame=np.array(frame, dtype=np.float64).reshape(2))  # fmt: skip


def rebuild(grains: Grains, pairs: PairList, space: Space, rlist: float,
            scratch: np.ndarray | None = None, shear: bool = True,
            ) -> tuple[Grains, PairList, np.ndarray]:  # fmt: skip
    """Wrap the periodic sides, renumber the grains in cell order, build the list within
    ``rlist`` [d] and carry the contact histories to it; with ``shear`` the skin test's frame
    follows the mean flow (``skin.shear_frame``, from the layers of cells), else it is fixed.
    Returns the new ``(grains, pairs, scratch)`` (the scan's scratch, for the next
    rebuild)."""
    space.wrap(grains.x, grains.image)
    x = grains.x
    lo, inv_cs, ncell = cell_grid(space.box, space.periodic, rlist, x)
    order, cell_start, cell_sorted = cell_sort(x, lo, inv_cs, ncell)
    for name in ("x", "v", "w", "f", "t", "frozen", "tag", "image"):
        setattr(grains, name, permute(getattr(grains, name), order))
    new_of_old = np.empty_like(order)
    new_of_old[order] = np.arange(order.shape[0])
    row_start, nbr, scratch = build_list(
        grains.x, grains.frozen, cell_sorted, cell_start, ncell, space.periodic, space.Lbox,
        space.inv_L, rlist, scratch,
    )  # fmt: skip
    hist = np.zeros((nbr.shape[0], 3))
    if pairs.npair:
        transfer_history(pairs.row_start, pairs.nbr, pairs.hist, new_of_old, row_start, nbr,
                         hist)  # fmt: skip
    grains.x_ref = grains.x.copy()
    if shear:
        nxy = int(ncell[0] * ncell[1])
        grains.u_ref, frame = shear_frame(grains.x, grains.v, grains.frozen, cell_start[::nxy],
                                          lo[2], inv_cs[2])  # fmt: skip
    else:
        grains.u_ref, frame = np.zeros(grains.n), FIXED_FRAME
    return grains, pair_list(grains.x, row_start, nbr, hist, space, frame), scratch
