"""Velocity Verlet with rotation (SPEC §4, LAMMPS fix nve/sphere), per grain, written once:
plain functions made around a backend's ``fma(a, b, c)`` (a * b + c rounded once) and compiled
by ``numba.njit`` in ``cpu.py`` and ``cuda.jit(device=True)`` in ``cuda.py``. Every update is one
explicit fused multiply-add, so that its rounding is fixed by this source, not by where a
compiler chose to fuse (``cpumath.fma``). Grain mass m = 1, moment of inertia I = m d^2 / 10."""

from ..constants import INV_INERTIA

# What a pass does once a grain's force and torque are summed (cpu._gather_kick, cuda._step).
GATHER_ONLY = 0  # store them (forces at the current state, nothing advanced)
GATHER_HALF_KICK = 1  # the step's second half kick (a call's last step)
GATHER_KICK_DRIFT = 2  # that, then the next step's first half kick and drift


def make_half_kick(fma):
    def half_kick(i, v, w, f0, f1, f2, t0, t1, t2, g, h):
        """v += h (F/m + g), w += h T/I for grain i (h = dt/2)."""
        v[i, 0] = fma(h, f0 + g[0], v[i, 0])
        v[i, 1] = fma(h, f1 + g[1], v[i, 1])
        v[i, 2] = fma(h, f2 + g[2], v[i, 2])
        w[i, 0] = fma(h * t0, INV_INERTIA, w[i, 0])
        w[i, 1] = fma(h * t1, INV_INERTIA, w[i, 1])
        w[i, 2] = fma(h * t2, INV_INERTIA, w[i, 2])

    return half_kick


def make_drift(fma):
    def drift(i, x, v, dt, x_ref, u_ref, s, r2):
        """x += dt v for grain i; returns 1 if its displacement since the list was built, less
        s u_ref[i] along x (``skin``: the mean flow's, s [tau] after the rebuild), is now above
        sqrt(r2) (a rebuild is due), else 0."""
        x[i, 0] = fma(dt, v[i, 0], x[i, 0])
        x[i, 1] = fma(dt, v[i, 1], x[i, 1])
        x[i, 2] = fma(dt, v[i, 2], x[i, 2])
        d0 = fma(-s, u_ref[i], x[i, 0] - x_ref[i, 0])
        d1 = x[i, 1] - x_ref[i, 1]
        d2 = x[i, 2] - x_ref[i, 2]
        return 1 if fma(d0, d0, fma(d1, d1, d2 * d2)) > r2 else 0

    return drift

