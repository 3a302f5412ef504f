"""CPU loop skeletons (Numba, all cores): pair forces, gather, velocity Verlet with rotation.

Threads share a partition of the cell-sorted grains into chunks that depends on the list only
(``neighbor.reach_chunks``): chunk c writes forces to itself and chunk c+1 only, and each grain
keeps two accumulators, one for its own chunk's rows and one for the chunk before's, so every
accumulator has a single writer that sums serially. Each thread takes a contiguous run of chunks
(a slab of the bed), its accumulators in a ring of rows that holds two chunks (in cache), the
ones across the slab's ends in a per-grain array. No atomics, no barriers, and the same sums in
the same order for any number of threads.

A step (SPEC §4, the scheme of LAMMPS fix nve/sphere):
  1. v += dt/2 (F/m + g), w += dt/2 T/I;  x += dt v          (``kick_drift``)
  2. rebuild the list if the skin test fails (``skin``)       (the driver)
  3. pair forces from the contact law at the new x and the half-step v, w   (``pair_pass``)
  4. F_i, T_i taken from the accumulators; v += dt/2 (F/m + g), w += dt/2 T/I
Steps 3 and 4 are one pass over the grains, and step 4 is fused with step 1 of the next step.
Grain mass is m = 1 and I = m d^2 / 10.
Frozen grains are never moved; their contact forces are still computed.

``params`` is ``model.law_params``'s array, read by name (``params[P_DT]``). The samplers'
loops (profile sums, slab contacts) are here too, around ``measure.deposits``.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange
from numba import uint64 as U

from ..cpumath import fma
from ..measure import deposits
from ..measure.deposits import NACC
from ..model import (
    P_A,
    P_CAP,
    P_DT,
    P_GAMMA_N,
    P_GAMMA_T,
    P_KN,
    P_KT,
    P_L,
    P_MU,
    P_RC,
    contact_force_cpu,
    gap_force_cpu,
    interaction_range2_cpu,
    make_contact_ij,
    pair_force_cpu,
)
from . import integrator
from .integrator import GATHER_HALF_KICK, GATHER_KICK_DRIFT, GATHER_ONLY
from .skin import skin_r2_cpu
from .space import min_image

_half_kick = njit(cache=True, inline="always", error_model="numpy")(
    integrator.make_half_kick(fma)
)
_drift = njit(cache=True, inline="always", error_model="numpy")(integrator.make_drift(fma))


# The contact law on listed pair k = (i, j) of the state arrays (model.make_contact_ij).
contact_ij = njit(cache=True, inline="always", error_model="numpy")(
    make_contact_ij(pair_force_cpu)
)


# Cost of a chunk in listed pairs: a touching pair (the full contact law, its history, the
# partner's velocities) costs several times a pair that only has its distance checked (8 times
# when measured with the one-loop pass, 4.8 ns per pair + 37 ns per contact; about 4 with the
# vectorized law, ~6 + ~25 ns, not re-tuned: with one z-layer per chunk the split is within a
# few % of even either way). The dense bottom of a bed has more contacts per pair than its
# dilute top, so pairs alone are a poor measure of a slab's work.
CONTACT_COST = 8


@njit(cache=True)
def chunk_owners(row_start, chunk_start, touch, nthreads):
    """Which of ``nthreads`` threads computes each chunk: contiguous runs of chunks holding
    about 1/nthreads of the work each (by each chunk's midpoint; work = listed pairs +
    CONTACT_COST x pairs touching at the last step, ``touch``), so that each thread keeps to
    its own slab of the bed, as an MPI rank would. Who computes a chunk never changes a sum
    (``pair_pass``)."""
    nchunk = chunk_start.shape[0] - 1
    owner = np.zeros(nchunk, np.int64)
    work = np.zeros(nchunk, np.int64)
    for c in range(nchunk):
        k0, k1 = row_start[chunk_start[c]], row_start[chunk_start[c + 1]]
        contacts = 0
        for k in range(k0, k1):
            contacts += touch[k]
        work[c] = k1 - k0 + CONTACT_COST * contacts
    total = max(work.sum(), 1)
    before = 0
    for c in range(nchunk):
        owner[c] = min((2 * before + work[c]) * nthreads // (2 * total), nthreads - 1)
        before += work[c]
    return owner


# The scratch of a thread's chunk (``pass_scratch``): rows of the touching pairs' inputs to the
# law (IN_*) and of their forces and torques, the gap pairs' separations (their forces written
# over them), and the pairs' indices (IDX_*), packed two in one int64 (one store less per pair
# and list in the distance loop): i << 32 | k for a contact (its j is nbr[k]), i << 32 | j for a
# gap pair, so grains and listed pairs must number below 2^32 (``pass_scratch`` checks).
IN_D, IN_DV, IN_WS, IN_U, IN_MEFF, N_IN = 0, 3, 6, 9, 12, 13
IDX_C, IDX_G, N_IDX = 0, 1, 2
LOW32 = U(0xFFFFFFFF)
ALL_ROWS = U(0xFFFFFFFFFFFFFFFF)  # the row mask of a per-grain array of sums: grain i at row i


@njit(cache=True)
def pass_scratch(row_start, chunk_start, nthreads):
    """Scratch for ``pair_pass``, one slab per thread, as long as the longest chunk's pairs,
    and each thread's ring of force sums (``ring_rows`` rows of 12, zero)."""
    if row_start[-1] >= 1 << 32:
        raise ValueError("pair_pass packs pair indices in 32 bits: 2^32 listed pairs or more")
    cap = 1
    for c in range(chunk_start.shape[0] - 1):
        cap = max(cap, row_start[chunk_start[c + 1]] - row_start[chunk_start[c]])
    return (np.empty((nthreads, N_IN, cap)), np.empty((nthreads, 6, cap)),
            np.empty((nthreads, 3, cap)), np.empty((nthreads, N_IDX, cap), np.int64),
            np.zeros((nthreads, ring_rows(chunk_start), 12)))  # fmt: skip


@njit(cache=True)
def ring_rows(chunk_start):
    """Rows of a thread's ring of force sums: a power of two no smaller than any two
    consecutive chunks, so that grain i's row ``i & (rows - 1)`` is unique among the grains a
    chunk's rows write to (its own and the next chunk's)."""
    most = 1
    for c in range(chunk_start.shape[0] - 1):
        most = max(most, chunk_start[min(c + 2, chunk_start.shape[0] - 1)] - chunk_start[c])
    rows = 1
    while rows < most:
        rows *= 2
    return rows


# fastmath={"contract"}: fused multiply-adds, as in the law (model._LAW_FLAGS).
@njit(parallel=True, cache=True, error_model="numpy", fastmath={"contract"})
def pair_pass(x, v, w, f, t, frozen, row_start, nbr, hist, touch, wrap, chunk_start, owner, acc,
              Lbox, inv_L, params, g, mode, x_ref, u_ref, s_ref, r2, nthreads,
              scratch):  # fmt: skip
    """Contact law on every listed pair, then each grain's force and torque taken and, per
    ``mode``, the kick (and drift) done: one pass over the grains per step. Returns the number
    of grains whose drift failed the skin test (GATHER_KICK_DRIFT; ``integrator.drift`` with
    ``u_ref``, ``s_ref``, ``r2``: ``skin``).

    The law's sums go to 12 columns per grain: 0-5 from the rows of the grain's own chunk,
    6-11 from the chunk before. Chunk c's rows reach only chunks c and c+1
    (``neighbor.reach_chunks``), so each column block of a grain has one writer chunk, summed
    serially: threads (``owner``, from ``chunk_owners``: contiguous runs of chunks) need no
    atomics and no barriers, and the sums are the same for any number of threads. A thread
    takes chunk c's grains as soon as it has done c's rows if it also did c-1's; the first
    chunk of each thread, whose chunk before is another thread's (and whose positions that
    thread still reads), is taken after the parallel loop. A thread sums into its ring
    (``scratch``'s last array, grain i at row ``i & (rows - 1)``, ``ring_rows``), which stays
    in cache: a per-grain array of sums, read, zeroed and written back every step, was a
    third of a step's memory traffic on large beds. The sums that cross a thread's slab's ends
    (its first chunk's own, its last chunk's to the next chunk) are moved to ``acc`` (N, 12)
    as the values they are, for the chunks taken after the loop; both are zero before and
    after. Histories of pairs not touching are zeroed (given that ``touch[k] = 0`` implies a
    zero history on entry, as ``state.touch_flags`` makes it); ``touch[k]`` (uint8) is 1
    exactly where pair k touched at this pass. ``scratch`` is ``pass_scratch``'s; rows with
    ``wrap[i] = 0`` (``neighbor.wrapped_rows``) need no periodic image; ``params[P_DT]`` is dt
    for the law and the kick.
    """
    A, rc, dt = params[P_A], params[P_RC], params[P_DT]
    rcut2 = interaction_range2_cpu(A, rc)
    cin, cout, gap, idx, ring = scratch
    rmask = U(ring.shape[1] - 1)
    nchunk = chunk_start.shape[0] - 1
    exceed = 0
    for part in prange(nthreads):
        sums = ring[part]
        for c in range(nchunk):
            if owner[c] == part:
                i0, i1 = chunk_start[c], chunk_start[c + 1]
                _chunk_pairs(i0, i1, x, v, w, frozen, row_start, nbr, hist, touch, wrap, sums,
                             rmask, Lbox, inv_L, params, rcut2, cin[part], cout[part],
                             gap[part], idx[part])  # fmt: skip
                if c > 0 and owner[c - 1] == part:
                    exceed += _gather_kick(i0, i1, x, v, w, f, t, frozen, sums, rmask, g, dt,
                                           mode, x_ref, u_ref, s_ref, r2)  # fmt: skip
                else:
                    _move_sums(sums, rmask, acc, i0, i1, 0)
                if c + 1 < nchunk and owner[c + 1] != part:
                    _move_sums(sums, rmask, acc, i1, chunk_start[c + 2], 6)
    for c in range(nchunk):
        if c == 0 or owner[c - 1] != owner[c]:
            exceed += _gather_kick(chunk_start[c], chunk_start[c + 1], x, v, w, f, t, frozen,
                                   acc, ALL_ROWS, g, dt, mode, x_ref, u_ref, s_ref,
                                   r2)  # fmt: skip
    return exceed


@njit(cache=True, error_model="numpy")
def _move_sums(sums, rmask, acc, i0, i1, col):
    # Columns col..col+5 of grains i0..i1-1 from a thread's ring to ``acc``, zeroed behind.
    for i in range(U(i0), U(i1)):
        r = i & rmask
        for m in range(col, col + 6):
            acc[i, m] = sums[r, m]
            sums[r, m] = 0.0


@njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _chunk_pairs(i0, i1, x, v, w, frozen, row_start, nbr, hist, touch, wrap, sums, rmask, Lbox,
                 inv_L, params, rcut2, cin, cout, gap, idx):  # fmt: skip
    # Rows i0..i1-1 in five loops, so that the law runs in loops with neither branches nor
    # indirect loads, which LLVM vectorizes (the whole pass is then ~1.5x faster at A = 0 and
    # ~1.7x at A = 0.8 than one loop over pairs with the law inside it).
    # 1. Every pair's separation and touch flag; the touching pairs (r < d) and, with cohesion,
    #    those in the gap compacted into the scratch (the law's two kinds of pair, SPEC §3).
    # Indices are cast to uint64 (``U``) in these loops: numba wraps negative signed indices
    # around, a few instructions per access that the pass measured at ~8 % of its time.
    if rcut2 > 1.0:
        nc, ng = _separations(i0, i1, x, row_start, nbr, wrap, Lbox, inv_L, rcut2, touch,
                              hist, cin, gap, idx, True)  # fmt: skip
    else:
        nc, ng = _separations(i0, i1, x, row_start, nbr, wrap, Lbox, inv_L, rcut2, touch,
                              hist, cin, gap, idx, False)  # fmt: skip
    # 2. The touching pairs' velocities and histories.
    for q in range(U(nc)):
        ik = U(idx[IDX_C, q])
        i = ik >> U(32)
        k = ik & LOW32
        j = U(nbr[k])
        for a in range(3):
            cin[IN_DV + a, q] = v[i, a] - v[j, a]
            cin[IN_WS + a, q] = w[i, a] + w[j, a]
            cin[IN_U + a, q] = hist[k, a]
        cin[IN_MEFF, q] = 1.0 if (frozen[i] or frozen[j]) else 0.5  # SPEC §2: m against a wall
    # 3. The law on the touching pairs.
    _contact_forces(nc, cin, cout, params)
    # 4. Their forces and torques summed, their histories stored.
    for q in range(U(nc)):
        ik = U(idx[IDX_C, q])
        i = ik >> U(32)
        k = ik & LOW32
        j = U(nbr[k])
        # Loaded once: the stores below may alias the scratch.
        fx, fy, fz = cout[0, q], cout[1, q], cout[2, q]
        tx, ty, tz = cout[3, q], cout[4, q], cout[5, q]
        for a in range(3):
            hist[k, a] = cin[IN_U + a, q]
        b = 0 if j < U(i1) else 6  # j in this chunk, or in the next one
        ri, rj = i & rmask, j & rmask
        _add_pair(sums, ri, 0, rj, b, fx, fy, fz, -1.0)  # the force: -F on j
        _add_pair(sums, ri, 3, rj, b + 3, tx, ty, tz, 1.0)  # the torque, the same on both
    # 5. The gap pairs (A > 0): eq. 6 alone (SPEC §3: no damping or friction in the gap).
    if ng > 0:
        _gap_forces(ng, gap, params[P_A], params[P_L])
        for q in range(U(ng)):
            ij = U(idx[IDX_G, q])
            i = ij >> U(32)
            j = ij & LOW32
            b = 0 if j < U(i1) else 6
            _add_pair(sums, i & rmask, 0, j & rmask, b, gap[0, q], gap[1, q], gap[2, q], -1.0)


@njit(cache=True, inline="always", error_model="numpy")
def _add_pair(sums, ri, ci, rj, cj, ax, ay, az, sj):
    # (ax, ay, az) to row ri's columns ci.., sj times it to row rj's columns cj.. (sj = +-1:
    # exact, the same sums as adding or subtracting).
    sums[ri, ci] += ax
    sums[ri, ci + 1] += ay
    sums[ri, ci + 2] += az
    sums[rj, cj] += sj * ax
    sums[rj, cj + 1] += sj * ay
    sums[rj, cj + 2] += sj * az


@njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _separations(i0, i1, x, row_start, nbr, wrap, Lbox, inv_L, rcut2, touch, hist, cin, gap,
                 idx, cohesive):
    # Without a branch on the distance: each pair is written at the ends of both lists and kept
    # where it counts. ``cohesive`` is a constant at each call, so the gap list costs nothing at
    # A = 0. The touch flags are set here; a pair that has just left contact (the one rare
    # branch) forgets its history, so that, as touch = 0 implies a zero history on entry
    # (``state.touch_flags``), every pair not touching has none on exit (SPEC §3), without a
    # store to every pair's history.
    nc = 0
    ng = 0
    L0, L1, L2 = Lbox[0], Lbox[1], Lbox[2]
    iL0, iL1, iL2 = inv_L[0], inv_L[1], inv_L[2]
    for i in range(i0, i1):
        periodic_row = wrap[i] != 0
        xi0, xi1, xi2 = x[i, 0], x[i, 1], x[i, 2]  # held: the stores below may alias x
        hi = U(i) << U(32)
        for k in range(U(row_start[i]), U(row_start[i + 1])):
            j = U(nbr[k])
            dx = xi0 - x[j, 0]
            dy = xi1 - x[j, 1]
            dz = xi2 - x[j, 2]
            if periodic_row:  # the minimum image, as space.min_image
                dx -= L0 * np.rint(dx * iL0)
                dy -= L1 * np.rint(dy * iL1)
                dz -= L2 * np.rint(dz * iL2)
            rsq = dx * dx + dy * dy + dz * dz
            now = rsq < 1.0
            if touch[k] > now:  # just out of contact: the history is forgotten (SPEC §3)
                hist[k, 0] = 0.0
                hist[k, 1] = 0.0
                hist[k, 2] = 0.0
            touch[k] = now
            qc = U(nc)
            cin[IN_D, qc] = dx
            cin[IN_D + 1, qc] = dy
            cin[IN_D + 2, qc] = dz
            idx[IDX_C, qc] = hi | k
            nc += now
            if cohesive:
                qg = U(ng)
                gap[0, qg] = dx
                gap[1, qg] = dy
                gap[2, qg] = dz
                idx[IDX_G, qg] = hi | j
                ng += (rsq >= 1.0) & (rsq < rcut2)
    return nc, ng


@njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _contact_forces(nc, cin, cout, params):
    # model.contact_force on scratch columns 0..nc-1: forces and torques to ``cout``, the new
    # histories over the old ones in ``cin``.
    kn, kt, gamma_n, gamma_t = params[P_KN], params[P_KT], params[P_GAMMA_N], params[P_GAMMA_T]
    mu, A, l, dt, cap = params[P_MU], params[P_A], params[P_L], params[P_DT], params[P_CAP]
    for q in range(nc):
        fx, fy, fz, tx, ty, tz, ux, uy, uz = contact_force_cpu(
            cin[0, q], cin[1, q], cin[2, q], cin[3, q], cin[4, q], cin[5, q],
            cin[6, q], cin[7, q], cin[8, q], cin[9, q], cin[10, q], cin[11, q], cin[12, q],
            kn, kt, gamma_n, gamma_t, mu, A, l, dt, cap,
        )  # fmt: skip
        cout[0, q] = fx
        cout[1, q] = fy
        cout[2, q] = fz
        cout[3, q] = tx
        cout[4, q] = ty
        cout[5, q] = tz
        cin[IN_U, q] = ux
        cin[IN_U + 1, q] = uy
        cin[IN_U + 2, q] = uz


@njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _gap_forces(ng, gap, A, l):
    # model.gap_force (eq. 6) on scratch columns 0..ng-1, the force on i over r_i - r_j.
    for q in range(ng):
        gap[0, q], gap[1, q], gap[2, q] = gap_force_cpu(gap[0, q], gap[1, q], gap[2, q], A, l)


# The kicks and drifts run in two places, here and in ``kick_drift``: a grain's
# v += dt/2 (F/m + g) must round the same whether a call ends or goes on, and whichever thread
# takes its chunk (results do not depend on how a run is cut into calls, nor on the thread
# count), hence the integrator's explicit fused multiply-adds (``integrator``).
@njit(cache=True, error_model="numpy")
def _gather_kick(i0, i1, x, v, w, f, t, frozen, sums, rmask, g, dt, mode, x_ref, u_ref, s_ref,
                 r2):  # fmt: skip
    # Grains i0..i1-1: force and torque from their rows ``i & rmask`` of ``sums`` (left zero
    # for the next step), then the kick (and drift) per ``mode``; returns how many failed the
    # skin test.
    exceed = 0
    for i in range(U(i0), U(i1)):
        r = i & rmask
        f0 = sums[r, 0] + sums[r, 6]
        f1 = sums[r, 1] + sums[r, 7]
        f2 = sums[r, 2] + sums[r, 8]
        t0 = sums[r, 3] + sums[r, 9]
        t1 = sums[r, 4] + sums[r, 10]
        t2 = sums[r, 5] + sums[r, 11]
        for m in range(12):
            sums[r, m] = 0.0
        if mode != GATHER_KICK_DRIFT:
            # Stored only where a call ends (the next call's first half kick and the public
            # ``forces`` read them): mid-run they would be a write stream nobody reads.
            f[i, 0] = f0
            f[i, 1] = f1
            f[i, 2] = f2
            t[i, 0] = t0
            t[i, 1] = t1
            t[i, 2] = t2
        # The end of the step per mode, as cuda._gather_kick. Written out in each backend: as
        # one shared inlined function its arrays pass through two levels of inlining, which
        # costs calls per grain (this pass measured 20-30 % slower).
        if mode == GATHER_ONLY or frozen[i]:
            continue
        h = 0.5 * dt
        _half_kick(i, v, w, f0, f1, f2, t0, t1, t2, g, h)
        if mode == GATHER_KICK_DRIFT:
            # The next step's first half kick, separate so rounding matches unfused steps.
            _half_kick(i, v, w, f0, f1, f2, t0, t1, t2, g, h)
            exceed += _drift(i, x, v, dt, x_ref, u_ref, s_ref, r2)
    return exceed


@njit(parallel=True, cache=True, error_model="numpy")
def kick_drift(x, v, w, f, t, frozen, g, dt, x_ref, u_ref, s_ref, r2):
    """First half kick and drift of a step from stored forces; returns the rebuild count."""
    h = 0.5 * dt
    exceed = 0
    for i in prange(x.shape[0]):
        if frozen[i]:
            continue
        _half_kick(i, v, w, f[i, 0], f[i, 1], f[i, 2], t[i, 0], t[i, 1], t[i, 2], g, h)
        exceed += _drift(i, x, v, dt, x_ref, u_ref, s_ref, r2)
    return exceed


@njit(cache=True)
def skin_test(test, since, dt):
    """``(s, r2)`` of the skin test (``skin``) for positions ``since`` drifts after the
    rebuild: ``test`` = skin, r_int [d] and the list's frame (shear, base_speed). r2 = -1 where
    the frozen grains' term alone fails it (every moving grain then fails)."""
    s = since * dt
    return s, skin_r2_cpu(test[0], test[1], test[2], test[3], s)


@njit(cache=True)
def advance(x, v, w, f, t, frozen, row_start, nbr, hist, touch, wrap, chunk_start, acc, Lbox,
            inv_L, params, g, x_ref, u_ref, test, since, nsteps, first_drift,
            nthreads):  # fmt: skip
    """Run up to ``nsteps`` velocity-Verlet steps on a fixed list, the positions ``since``
    drifts after the list was built (``skin_test``'s ``test``).

    Returns ``(done, mid)``: ``done`` full steps were completed; if ``mid`` the next step has
    already kicked and drifted and needs a list rebuild before its forces (call again with
    ``first_drift=False``).
    """
    dt = params[P_DT]
    if nsteps <= 0:
        return 0, False
    owner = chunk_owners(row_start, chunk_start, touch, nthreads)
    scratch = pass_scratch(row_start, chunk_start, nthreads)
    if first_drift:
        since += 1
        s_ref, r2 = skin_test(test, since, dt)
        if kick_drift(x, v, w, f, t, frozen, g, dt, x_ref, u_ref, s_ref, r2) > 0:
            return 0, True
    for s in range(nsteps):
        last = s == nsteps - 1
        since += 1
        s_ref, r2 = skin_test(test, since, dt)
        exceed = pair_pass(x, v, w, f, t, frozen, row_start, nbr, hist, touch, wrap, chunk_start,
                           owner, acc, Lbox, inv_L, params, g,
                           GATHER_HALF_KICK if last else GATHER_KICK_DRIFT, x_ref, u_ref, s_ref,
                           r2, nthreads, scratch)  # fmt: skip
        if last:
            return nsteps, False
        if exceed > 0:
            return s + 1, True
    return nsteps, False


@njit(parallel=True, cache=True, error_model="numpy")
def max_overlap(x, row_start, nbr, Lbox, inv_L):
    """Largest overlap d - r over the listed pairs [d] (0 if none touch)."""
    n = x.shape[0]
    best = np.zeros(n)
    for i in prange(n):
        m = 0.0
        for k in range(row_start[i], row_start[i + 1]):
            j = nbr[k]
            dx, dy, dz = min_image(x, i, j, Lbox, inv_L)
            ov = 1.0 - np.sqrt(dx * dx + dy * dy + dz * dz)
            if ov > m:
                m = ov
        best[i] = m
    return best


@njit(parallel=True, cache=True, error_model="numpy")
def touching_pairs(x, row_start, nbr, Lbox, inv_L):
    """Number of listed pairs closer than one diameter (in contact)."""
    total = 0
    for i in prange(x.shape[0]):
        for k in range(row_start[i], row_start[i + 1]):
            dx, dy, dz = min_image(x, i, nbr[k], Lbox, inv_L)
            if dx * dx + dy * dy + dz * dz < 1.0:
                total += 1
    return total


# --- the samplers' loops (``measure.deposits`` holds what each grain and pair adds) ----------


@njit(cache=True, inline="always")
def _add(acc, b, m, value):
    acc[b, m] += value


_grain_deposit = njit(cache=True, inline="always", error_model="numpy")(
    deposits.make_grain_deposit(
        njit(cache=True, inline="always")(deposits.slab_volume), _add
    )
)
_pair_deposit = njit(cache=True, inline="always", error_model="numpy")(
    deposits.make_pair_deposit(
        contact_ij, min_image, njit(cache=True, inline="always")(deposits.branch_share), _add
    )
)
_slab_contact = njit(cache=True, inline="always")(deposits.slab_contact)
_slab_row = njit(cache=True, inline="always")(deposits.slab_row)
SAMPLE_CHUNKS = 8  # partial sums per sample, added in a fixed order (any thread count)


@njit(cache=True, inline="always")
def _add_parts(part, acc):
    # The chunks' partial sums into ``acc``, chunk by chunk.
    for c in range(part.shape[0]):
        for b in range(part.shape[1]):
            for m in range(part.shape[2]):
                acc[b, m] += part[c, b, m]


@njit(parallel=True, cache=True, error_model="numpy")
def grain_sums(x, v, frozen, dz, nbins, acc):
    """Add every grain's ``deposits.make_grain_deposit`` terms to ``acc`` (nbins, NACC)."""
    n = x.shape[0]
    part = np.zeros((SAMPLE_CHUNKS, nbins, NACC))
    for c in prange(SAMPLE_CHUNKS):
        pc = part[c]
        for i in range(c * n // SAMPLE_CHUNKS, (c + 1) * n // SAMPLE_CHUNKS):
            _grain_deposit(pc, i, x, v, frozen, dz, nbins)
    _add_parts(part, acc)


@njit(parallel=True, cache=True, error_model="numpy")
def pair_sums(x, v, w, frozen, row_start, nbr, hist, Lbox, inv_L, params, dz, nbins, acc):
    """Add every listed pair's ``deposits.make_pair_deposit`` terms to ``acc``."""
    n = x.shape[0]
    part = np.zeros((SAMPLE_CHUNKS, nbins, NACC))
    rcut2 = interaction_range2_cpu(params[P_A], params[P_RC])
    for c in prange(SAMPLE_CHUNKS):
        pc = part[c]
        for i in range(c * n // SAMPLE_CHUNKS, (c + 1) * n // SAMPLE_CHUNKS):
            for k in range(row_start[i], row_start[i + 1]):
                _pair_deposit(pc, i, k, x, v, w, frozen, nbr, hist, Lbox, inv_L, params, rcut2,
                              dz, nbins)  # fmt: skip
    _add_parts(part, acc)


@njit(parallel=True, cache=True, error_model="numpy")
def slab_contacts(x, tag, row_start, nbr, Lbox, inv_L, zlo, zhi, r2):
    """Keys tag_lo * N + tag_hi of the listed pairs closer than sqrt(r2) whose midpoint lies in
    zlo <= z <= zhi, the midpoints' heights [d] and the separations r_i - r_j (M, 3) [d]
    (unsorted, in one order)."""
    n = x.shape[0]
    counts = np.zeros(n, np.int64)
    for i in prange(n):
        if not _slab_row(x[i, 2], zlo, zhi, r2):
            continue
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
    zmid = np.empty(start[n])
    rij = np.empty((start[n], 3))
    for i in prange(n):
        if start[i + 1] == start[i]:
            continue
        k = start[i]
        for q in range(row_start[i], row_start[i + 1]):
            j = nbr[q]
            dx, dy, dz = min_image(x, i, j, Lbox, inv_L)
            if _slab_contact(dx, dy, dz, x[i, 2], zlo, zhi, r2):
                a, b = tag[i], tag[j]
                keys[k] = min(a, b) * n + max(a, b)
                zmid[k] = x[i, 2] - 0.5 * dz
                rij[k, 0], rij[k, 1], rij[k, 2] = dx, dy, dz
                k += 1
    return keys, zmid, rij
