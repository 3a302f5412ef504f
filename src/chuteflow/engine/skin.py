"""When the neighbour list must be rebuilt: the skin test in the frame of the mean flow.

The plain test (SPEC §4) rebuilds once any grain has moved half the skin since the list was
built. In a chute that is the surface's mean motion, tens of sqrt(g d), though neighbours move
together: a list built with range r_int + skin stays complete while no two grains' displacements
differ by the skin. This test measures them against the mean flow instead. At each rebuild the
bed's layers of cells give a profile U(z) of the mean x velocity (continuous, piecewise linear
between the layers' centres, its steepest slope ``shear``); grain i's reference velocity is
u_i = U(z_i) at its height then. After s [tau], with D_i the displacement since the rebuild and
e_i = D_i - s u_i x̂ (a frozen grain's is -s U(z_i), at most s ``base_speed``: its stored u_ref
is 0, as it is never tested), any two grains within reach now had
|z_i - z_j| < r_int + 2 E at the rebuild (E = max |e_i|, U has no z part), so

    |D_i - D_j| <= |e_i| + |e_j| + s |u_i - u_j| <= 2 E + s shear (r_int + 2 E),

and the list is complete while that is below the skin: while every moving grain has
|e_i| < R(s) = (skin - s shear r_int) / (2 + 2 s shear) and the frozen grains' own term,
s max |U(z_frozen)| (``base_speed``), is below R(s) too. With U = 0 this is the plain test
(R = skin / 2). It holds for any U; the profile only makes R large where the flow is a shear
flow. On the dense flows of ``benchmarks/`` it cut rebuilds 2-5 fold.

Plain functions, compiled by ``numba.njit`` here and ``cuda.jit(device=True)`` in ``cuda.py``
with the same explicit fused multiply-adds, so that both backends rebuild at the same steps.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..cpumath import fma

# A layer enters the profile if it holds at least this many grains and a quarter of the
# fullest layer's: a sparse layer's mean would only steepen the profile (its grains keep U of
# the layer below and are tested against it like any other).
MIN_LAYER = 4


def layer_sum(i0, i1, v, frozen):
    """Sum of the moving grains' x velocities among grains i0..i1-1 (a layer of cells in the
    cell order), in index order."""
    s = 0.0
    for i in range(i0, i1):
        if not frozen[i]:
            s += v[i, 0]
    return s


def profile_from_sums(vsum, count, nl, U):
    """U[k] (nl) at the layers' centres from their sums and grain counts: the layer's mean over
    all its grains (frozen ones at rest), or the layer below's value where the layer is sparse
    (0 below every full one). Returns the largest step |U[k + 1] - U[k]| [sqrt(g d)]."""
    most = 0
    for k in range(nl):
        most = max(most, count[k])
    least = max(MIN_LAYER, most // 4)
    prev = 0.0
    step = 0.0
    for k in range(nl):
        n = count[k]
        U[k] = vsum[k] / n if n >= least else prev
        if k > 0:
            step = max(step, abs(U[k] - prev))
        prev = U[k]
    return step


def make_frame_velocity(fma):
    def frame_velocity(z, U, nl, lo, inv_h):
        """U at height z [d]: linear between the centres lo + (k + 1/2) / inv_h of layers k and
        k + 1, constant beyond the first and last."""
        if nl < 2:
            return U[0]
        t = fma(z - lo, inv_h, -0.5)
        k = int(math.floor(t))  # (numba-cuda has no np.floor in device code)
        k = min(max(k, 0), nl - 2)
        f = min(max(t - k, 0.0), 1.0)
        return fma(f, U[k + 1] - U[k], U[k])

    return frame_velocity


def make_skin_r2(fma):
    def skin_r2(skin, r_int, shear, base, s):
        """R(s)^2 [d^2] for the moving grains' |e_i|^2, s [tau] after the rebuild; -1 where the
        frozen grains' term s base_speed alone reaches R(s) (every moving grain then fails)."""
        ls = shear * s
        R = fma(-ls, r_int, skin) / fma(2.0, ls, 2.0)
        if R <= s * base:
            return -1.0
        return R * R

    return skin_r2


frame_velocity_cpu = njit(cache=True, inline="always")(make_frame_velocity(fma))
skin_r2_cpu = njit(cache=True, inline="always")(make_skin_r2(fma))
_layer_sum = njit(cache=True, inline="always")(layer_sum)
_profile_from_sums = njit(cache=True)(profile_from_sums)


@njit(cache=True)
def _frame(x, v, frozen, layer_start, lo, inv_h, u_ref):
    nl = layer_start.shape[0] - 1
    vsum = np.empty(nl)
    count = np.empty(nl, np.int64)
    for k in range(nl):
        vsum[k] = _layer_sum(layer_start[k], layer_start[k + 1], v, frozen)
        count[k] = layer_start[k + 1] - layer_start[k]
    U = np.zeros(max(nl, 1))
    step = _profile_from_sums(vsum, count, nl, U)
    base = 0.0
    for i in range(x.shape[0]):
        u = frame_velocity_cpu(x[i, 2], U, nl, lo, inv_h)
        if frozen[i]:
            u_ref[i] = 0.0
            base = max(base, abs(u))
        else:
            u_ref[i] = u
    return step * inv_h, base


def shear_frame(x: np.ndarray, v: np.ndarray, frozen: np.ndarray, layer_start: np.ndarray,
                lo: float, inv_h: float) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The frame of a rebuild for grains in cell order: ``u_ref`` (N,) [sqrt(g d)] and
    ``frame`` = (shear [1/tau], base_speed [sqrt(g d)]). ``layer_start`` (layers + 1): where each
    layer of cells begins in the cell order, the first at height ``lo`` [d], 1 / ``inv_h`` [d]
    apart."""
    u_ref = np.zeros(x.shape[0])
    shear, base = _frame(x, v, frozen, np.ascontiguousarray(layer_start, np.int64), float(lo),
                         float(inv_h), u_ref)  # fmt: skip
    return u_ref, np.array([shear, base])


FIXED_FRAME = np.zeros(2)  # the plain test: U = 0
