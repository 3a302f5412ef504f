"""The contact law of SPEC §3 (paper eqs. 2-7), written once.

The law is plain Python functions of scalars with no allocation, so that the same source is
compiled by ``numba.njit`` for the CPU and by ``numba.cuda.jit(device=True)`` for the GPU. Its
pieces: ``cohesive_force`` (eq. 6, made by ``make_cohesive_force`` around a backend's exp),
``contact_force`` (a touching pair, r < d: eqs. 2-7, made by ``make_contact_force``),
``gap_force`` (a pair in the gap: eq. 6 alone) and ``pair_force`` (any pair: the range check,
then ``gap_force`` or ``contact_force``).
Every backend calls these; there is no second copy. The CPU's pair pass calls
``contact_force_cpu`` on its touching pairs and ``gap_force_cpu`` on its gap pairs in
loops that LLVM vectorizes, which is why the law has no branch a select cannot replace and why
the CPU's exp is ``cpumath.exp_neg`` (within 2 ulp of ``math.exp``; the GPU keeps math.exp).

Conventions (SPEC §3): r_ij = r_i - r_j, n = r_ij / r, overlap delta = d - r with d = 1.
The force returned is the force on grain i (grain j receives its negative). The torque returned
is the torque on grain i, which for equal radii is also the torque on grain j:
tau = -(d/2) n x F_t.

Choices where SPEC allows two (stated as the issue asks):
- the spin term of the relative tangential velocity uses the contact radii,
  v_t = v_ij - v_n - (d/2) (w_i + w_j) x n, as LAMMPS gran/hooke/history does (eq. 3 writes
  |r_ij|/2; the difference is of order delta);
- the elastic tangential displacement is kept in the tangent plane by subtracting its normal
  component (as gran/hooke/history), without restoring its magnitude;
- the Coulomb cap |F_t| <= mu |F_n| uses the full normal force including the cohesive force
  (eq. 4 puts F^c inside F_n); ``cap_cohesion = 0`` gives LAMMPS's cap (elastic + damping only),
  for cross-validation against a LAMMPS table overlay.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .cpumath import exp_neg as exp_neg_cpu


def exp_neg(t):
    """exp(-t): the plain (Python, GPU) exponential of eq. 6."""
    return math.exp(-t)


def make_cohesive_force(exp_neg):
    """Eq. 6 with a backend's ``exp_neg(t) = exp(-t)``."""

    def cohesive_force(delta, A, l):
        """Eq. 6: F^c = (2 A delta / l^2) exp(-delta^2 / l^2) [m g] along n, repulsive for
        delta = d - r > 0 and attractive in the gap; the caller checks r < d + rc. 0 if A = 0."""
        if A > 0.0:
            il2 = 1.0 / (l * l)
            return 2.0 * A * delta * il2 * exp_neg((delta * delta) * il2)
        return 0.0

    return cohesive_force


cohesive_force = make_cohesive_force(exp_neg)


def make_contact_force(cohesive):
    """The law of a touching pair (r < d) for a backend's compiled ``cohesive_force``."""

    def contact_force(
        dx, dy, dz,          # r_i - r_j [d], |r_i - r_j| < d
        dvx, dvy, dvz,       # v_i - v_j [v0]
        wsx, wsy, wsz,       # w_i + w_j [1/tau]
        ux, uy, uz,          # tangential elastic displacement carried by the contact [d]
        m_eff,               # effective mass [m]
        kn, kt, gamma_n, gamma_t, mu, A, l, dt,
        cap_cohesion,        # 1: the Coulomb cap sees F_n with cohesion (eq. 4); 0: as LAMMPS
    ):  # fmt: skip
        """Force and torque on grain i from touching grain j, and the updated history:
        ``(fx, fy, fz, tx, ty, tz, ux, uy, uz)`` [m g], [m g d], [d]."""
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        rinv = 1.0 / r
        nx = dx * rinv
        ny = dy * rinv
        nz = dz * rinv
        delta = 1.0 - r
        fc = cohesive(delta, A, l)

        # Normal part, eq. 2: kn delta n - m_eff gamma_n v_n.
        vn = dvx * nx + dvy * ny + dvz * nz
        fn = kn * delta - m_eff * gamma_n * vn + fc

        # Relative tangential velocity at the contact point, eq. 3 (contact radii d/2).
        vtx = dvx - vn * nx - 0.5 * (wsy * nz - wsz * ny)
        vty = dvy - vn * ny - 0.5 * (wsz * nx - wsx * nz)
        vtz = dvz - vn * nz - 0.5 * (wsx * ny - wsy * nx)

        # Elastic tangential displacement: accumulate, then project onto the tangent plane.
        ux += vtx * dt
        uy += vty * dt
        uz += vtz * dt
        un = ux * nx + uy * ny + uz * nz
        ux -= un * nx
        uy -= un * ny
        uz -= un * nz

        # Tangential force, eq. 5, and the Coulomb cap, eq. 7, written as selects (no branch):
        # where it slips, u_t is rescaled so that -kt u_t - m_eff gamma_t v_t has magnitude
        # mu |F_n|; elsewhere s = 1 leaves both unchanged.
        ftx = -kt * ux - m_eff * gamma_t * vtx
        fty = -kt * uy - m_eff * gamma_t * vty
        ftz = -kt * uz - m_eff * gamma_t * vtz
        ft2 = ftx * ftx + fty * fty + ftz * ftz
        fmax = mu * abs(fn - (1.0 - cap_cohesion) * fc)
        slip = (ft2 > fmax * fmax) & (ft2 > 0.0)  # squares: no square root when sticking
        s = fmax / math.sqrt(ft2) if slip else 1.0
        c = m_eff * gamma_t / kt
        ux = s * (ux + c * vtx) - c * vtx if slip else ux
        uy = s * (uy + c * vty) - c * vty if slip else uy
        uz = s * (uz + c * vtz) - c * vtz if slip else uz
        ftx *= s
        fty *= s
        ftz *= s

        # Torque on i (and on j): -(d/2) n x F_t.
        tx = -0.5 * (ny * ftz - nz * fty)
        ty = -0.5 * (nz * ftx - nx * ftz)
        tz = -0.5 * (nx * fty - ny * ftx)

        return (
            fn * nx + ftx, fn * ny + fty, fn * nz + ftz,
            tx, ty, tz,
            ux, uy, uz,
        )  # fmt: skip

    return contact_force


def make_gap_force(cohesive):
    """The law of a pair in the cohesive gap (d <= r < d + rc) for a backend's compiled
    ``cohesive_force``: eq. 6 alone, no damping or friction (SPEC §3)."""

    def gap_force(dx, dy, dz, A, l):
        """Force on grain i [m g] from grain j at r_i - r_j = (dx, dy, dz) [d]."""
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        fr = cohesive(1.0 - r, A, l) / r
        return fr * dx, fr * dy, fr * dz

    return gap_force


def make_pair_force(cohesive, contact, gap):
    """The law of any listed pair for a backend's compiled ``cohesive_force``,
    ``contact_force`` and ``gap_force`` (one source for the CPU's njit and the GPU's
    cuda.jit(device=True))."""

    def pair_force(
        dx, dy, dz,          # r_i - r_j [d]
        dvx, dvy, dvz,       # v_i - v_j [v0]
        wsx, wsy, wsz,       # w_i + w_j [1/tau]
        ux, uy, uz,          # tangential elastic displacement carried by the contact [d]
        m_eff,               # effective mass [m]
        kn, kt, gamma_n, gamma_t, mu, A, l, rc, dt,
        cap_cohesion=1.0,    # 1: the Coulomb cap sees F_n with cohesion (eq. 4); 0: as LAMMPS
    ):  # fmt: skip
        """Force and torque on grain i from grain j, and the updated tangential history.

        Returns ``(fx, fy, fz, tx, ty, tz, ux, uy, uz)``: force on i [m g], torque on i [m g d],
        and the new elastic tangential displacement [d] (zero when the grains are not touching).
        """
        rsq = dx * dx + dy * dy + dz * dz
        rcut = 1.0 + rc
        if rsq >= rcut * rcut:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        if rsq >= 1.0:
            # In the gap: cohesion only, no damping, no friction; the history is forgotten.
            fx, fy, fz = gap(dx, dy, dz, A, l)
            return fx, fy, fz, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        return contact(dx, dy, dz, dvx, dvy, dvz, wsx, wsy, wsz, ux, uy, uz, m_eff,
                       kn, kt, gamma_n, gamma_t, mu, A, l, dt, cap_cohesion)  # fmt: skip

    return pair_force


contact_force = make_contact_force(cohesive_force)
gap_force = make_gap_force(cohesive_force)
pair_force = make_pair_force(cohesive_force, contact_force, gap_force)  # plain Python


# The law's parameters as the one float64 array every kernel takes (``law_params``), read by
# these names: params[P_KN], ... (module constants, frozen into the compiled kernels).
PARAM_NAMES = ("kn", "kt", "gamma_n", "gamma_t", "mu", "A", "l", "rc", "dt", "cap_cohesion")
P_KN, P_KT, P_GAMMA_N, P_GAMMA_T, P_MU, P_A, P_L, P_RC, P_DT, P_CAP = range(len(PARAM_NAMES))


def law_params(contact, dt: float) -> np.ndarray:
    """``PARAM_NAMES`` of a ``config.ContactConfig`` and the time step dt [tau]:
    cap_cohesion is 1 where the Coulomb cap sees the cohesive force (``coulomb_cap =
    "total"``, eq. 4), 0 as LAMMPS."""
    c = contact
    return np.array([c.kn, c.kt_value, c.gamma_n, c.gamma_t, c.mu, c.A, c.l, c.rc_value, dt,
                     1.0 if c.coulomb_cap == "total" else 0.0], dtype=np.float64)  # fmt: skip


def make_contact_ij(pair_force_compiled):
    """The contact law applied to listed pair k = (i, j) of the state arrays, for a backend's
    compiled ``pair_force``: one source for the CPU (njit) and the GPU (cuda.jit(device=True))."""

    def contact_ij(i, j, k, dx, dy, dz, v, w, frozen, hist, params, dt):
        # (dx, dy, dz) = r_i - r_j; dt = 0 holds the history. SPEC §2: against a frozen grain
        # the effective mass is m, else m/2.
        m_eff = 1.0 if (frozen[i] or frozen[j]) else 0.5
        return pair_force_compiled(
            dx, dy, dz,
            v[i, 0] - v[j, 0], v[i, 1] - v[j, 1], v[i, 2] - v[j, 2],
            w[i, 0] + w[j, 0], w[i, 1] + w[j, 1], w[i, 2] + w[j, 2],
            hist[k, 0], hist[k, 1], hist[k, 2],
            m_eff, params[P_KN], params[P_KT], params[P_GAMMA_N], params[P_GAMMA_T],
            params[P_MU], params[P_A], params[P_L], params[P_RC], dt, params[P_CAP],
        )  # fmt: skip

    return contact_ij


def interaction_range2(A, rc):
    """Squared centre distance [d^2] within which the law acts: d + rc with cohesion, d without."""
    return (1.0 + rc) * (1.0 + rc) if A > 0.0 else 1.0


def cohesive_potential(r, A, l, rc):
    """U(r) = -A exp(-(d - r)^2 / l^2) for r < d + rc, else 0 [m g d] (eq. 6)."""
    if r >= 1.0 + rc:
        return 0.0
    delta = 1.0 - r
    return -A * math.exp(-(delta * delta) / (l * l))


# error_model="numpy": no zero-division checks in the hot loop (a NaN is caught by the run's
# blow-up check instead of an exception). fastmath={"contract"} allows a * b + c as one fused
# multiply-add (one rounding instead of two; as the GPU does by default), no other relaxation
# (NaN and infinity still propagate). Numba's LLVM was seen to fuse without the flag too, so
# where rounding must not depend on the compiler's choice the kernels use cpumath.fma.
_LAW_FLAGS = {"cache": True, "error_model": "numpy", "fastmath": {"contract"}}
cohesive_force_cpu = numba.njit(inline="always", **_LAW_FLAGS)(make_cohesive_force(exp_neg_cpu))
contact_force_cpu = numba.njit(inline="always", **_LAW_FLAGS)(
    make_contact_force(cohesive_force_cpu)
)
gap_force_cpu = numba.njit(inline="always", **_LAW_FLAGS)(make_gap_force(cohesive_force_cpu))
pair_force_cpu = numba.njit(**_LAW_FLAGS)(
    make_pair_force(cohesive_force_cpu, contact_force_cpu, gap_force_cpu)
)
cohesive_potential_cpu = numba.njit(cache=True)(cohesive_potential)
interaction_range2_cpu = numba.njit(cache=True, inline="always")(interaction_range2)
