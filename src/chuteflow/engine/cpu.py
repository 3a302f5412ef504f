"""CPU loop skeletons (Numba, all cores): pair forces, gather, velocity Verlet with rotation.

Threads share a fixed partition of the cell-sorted grains into chunks (it depends on N only);
each chunk sums its pairs serially into its own buffer window, and each grain then adds the
windows that cover it in chunk order. No atomics, and the result is the same for any number of
threads.

A step (SPEC §4, the scheme of LAMMPS fix nve/sphere):
  1. v += dt/2 (F/m + g), w += dt/2 T/I;  x += dt v          (``_gather_kick``/``kick_drift``)
  2. rebuild the list if a grain moved more than skin/2       (the driver)
  3. pair forces from the contact law at the new x and the half-step v, w   (``pair_pass``)
  4. F_i, T_i gathered from the pairs; v += dt/2 (F/m + g), w += dt/2 T/I
Step 4 is fused with step 1 of the next step. Grain mass is m = 1 and I = m d^2 / 10.
Frozen grains are never moved; their contact forces are still computed.

``params`` is the float64 array (kn, kt, gamma_n, gamma_t, mu, A, l, rc, dt, cap_cohesion).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..model import interaction_range2_cpu, make_contact_ij, pair_force_cpu
from . import integrator
from .space import min_image

GATHER_ONLY = 0
GATHER_HALF_KICK = 1
GATHER_KICK_DRIFT = 2


_half_kick = njit(cache=True, inline="always", error_model="numpy")(integrator.half_kick)
_drift = njit(cache=True, inline="always", error_model="numpy")(integrator.drift)


# The contact law on listed pair k = (i, j) of the state arrays (model.make_contact_ij).
contact_ij = njit(cache=True, inline="always", error_model="numpy")(
    make_contact_ij(pair_force_cpu)
)


@njit(parallel=True, cache=True, error_model="numpy")
def pair_pass(x, v, w, frozen, row_start, nbr, hist, chunk_start, woff, wbuf, Lbox, inv_L,
              params):  # fmt: skip
    """Contact law on every listed pair, accumulated into each chunk's window of ``wbuf``.

    Chunk ``c`` owns grains ``chunk_start[c]:chunk_start[c+1]`` and the window
    ``wbuf[woff[c]:woff[c+1]]`` for grains ``chunk_start[c]`` onward (force, torque: 6 columns),
    which covers every j > i its rows reach. Each chunk is summed serially, so the sums do not
    depend on how many threads share the chunks. Histories of pairs not touching are zeroed.
    """
    A, rc, dt = params[5], params[7], params[8]
    rcut2 = interaction_range2_cpu(A, rc)
    for c in prange(chunk_start.shape[0] - 1):
        s0 = chunk_start[c]
        off = woff[c] - s0
        for q in range(woff[c], woff[c + 1]):
            for m in range(6):
                wbuf[q, m] = 0.0
        for i in range(s0, chunk_start[c + 1]):
            f0 = 0.0
            f1 = 0.0
            f2 = 0.0
            t0 = 0.0
            t1 = 0.0
            t2 = 0.0
            for k in range(row_start[i], row_start[i + 1]):
                j = nbr[k]
                dx, dy, dz = min_image(x, i, j, Lbox, inv_L)
                if dx * dx + dy * dy + dz * dz >= rcut2:
                    if hist[k, 0] != 0.0 or hist[k, 1] != 0.0 or hist[k, 2] != 0.0:
                        hist[k, 0] = 0.0
                        hist[k, 1] = 0.0
                        hist[k, 2] = 0.0
                    continue
                fx, fy, fz, tx, ty, tz, ux, uy, uz = contact_ij(
                    i, j, k, dx, dy, dz, v, w, frozen, hist, params, dt
                )
                hist[k, 0] = ux
                hist[k, 1] = uy
                hist[k, 2] = uz
                f0 += fx
                f1 += fy
                f2 += fz
                t0 += tx
                t1 += ty
                t2 += tz
                q = off + j
                wbuf[q, 0] -= fx
                wbuf[q, 1] -= fy
                wbuf[q, 2] -= fz
                wbuf[q, 3] += tx
                wbuf[q, 4] += ty
                wbuf[q, 5] += tz
            q = off + i
            wbuf[q, 0] += f0
            wbuf[q, 1] += f1
            wbuf[q, 2] += f2
            wbuf[q, 3] += t0
            wbuf[q, 4] += t1
            wbuf[q, 5] += t2


@njit(parallel=True, cache=True, error_model="numpy")
def gather_kick(x, v, w, f, t, frozen, chunk_of, first_chunk, chunk_start, woff, wbuf, g, dt,
                mode, x_ref, half_skin2):  # fmt: skip
    """Sum each grain's force and torque over the chunk windows that cover it (fixed order),
    then kick (and drift) per ``mode``.

    Returns the number of grains that moved more than half the skin since the last rebuild
    (only counted in mode GATHER_KICK_DRIFT).
    """
    h = 0.5 * dt
    exceed = 0
    for i in prange(x.shape[0]):
        f0 = 0.0
        f1 = 0.0
        f2 = 0.0
        t0 = 0.0
        t1 = 0.0
        t2 = 0.0
        for c in range(first_chunk[i], chunk_of[i] + 1):
            q = woff[c] + i - chunk_start[c]
            f0 += wbuf[q, 0]
            f1 += wbuf[q, 1]
            f2 += wbuf[q, 2]
            t0 += wbuf[q, 3]
            t1 += wbuf[q, 4]
            t2 += wbuf[q, 5]
        f[i, 0] = f0
        f[i, 1] = f1
        f[i, 2] = f2
        t[i, 0] = t0
        t[i, 1] = t1
        t[i, 2] = t2
        if mode == GATHER_ONLY or frozen[i]:
            continue
        _half_kick(i, v, w, f0, f1, f2, t0, t1, t2, g, h)
        if mode == GATHER_KICK_DRIFT:
            # The next step's first half kick, separate so rounding matches unfused steps.
            _half_kick(i, v, w, f0, f1, f2, t0, t1, t2, g, h)
            exceed += _drift(i, x, v, dt, x_ref, half_skin2)
    return exceed


@njit(parallel=True, cache=True, error_model="numpy")
def kick_drift(x, v, w, f, t, frozen, g, dt, x_ref, half_skin2):
    """First half kick and drift of a step from stored forces; returns the rebuild count."""
    h = 0.5 * dt
    exceed = 0
    for i in prange(x.shape[0]):
        if frozen[i]:
            continue
        _half_kick(i, v, w, f[i, 0], f[i, 1], f[i, 2], t[i, 0], t[i, 1], t[i, 2], g, h)
        exceed += _drift(i, x, v, dt, x_ref, half_skin2)
    return exceed


@njit(cache=True)
def advance(x, v, w, f, t, frozen, row_start, nbr, hist, chunk_start, woff, wbuf, chunk_of,
            first_chunk, Lbox, inv_L, params, g, x_ref, half_skin2, nsteps,
            first_drift):  # fmt: skip
    """Run up to ``nsteps`` velocity-Verlet steps on a fixed list.

    Returns ``(done, mid)``: ``done`` full steps were completed; if ``mid`` the next step has
    already kicked and drifted and needs a list rebuild before its forces (call again with
    ``first_drift=False``).
    """
    dt = params[8]
    if nsteps <= 0:
        return 0, False
    if first_drift:
        if kick_drift(x, v, w, f, t, frozen, g, dt, x_ref, half_skin2) > 0:
            return 0, True
    for s in range(nsteps):
        pair_pass(x, v, w, frozen, row_start, nbr, hist, chunk_start, woff, wbuf, Lbox, inv_L,
                  params)  # fmt: skip
        if s == nsteps - 1:
            gather_kick(x, v, w, f, t, frozen, chunk_of, first_chunk, chunk_start, woff, wbuf,
                        g, dt, GATHER_HALF_KICK, x_ref, half_skin2)  # fmt: skip
            return nsteps, False
        exceed = gather_kick(x, v, w, f, t, frozen, chunk_of, first_chunk, chunk_start, woff,
                             wbuf, g, dt, GATHER_KICK_DRIFT, x_ref, half_skin2)  # fmt: skip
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
