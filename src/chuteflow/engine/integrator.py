"""Velocity Verlet with rotation (SPEC §4, LAMMPS fix nve/sphere), per grain, written once:
plain functions compiled by ``numba.njit`` in ``cpu.py`` and ``cuda.jit(device=True)`` in
``cuda.py``. Grain mass m = 1, moment of inertia I = m d^2 / 10."""

INV_INERTIA = 10.0  # 1 / I (SPEC §3)


def half_kick(i, v, w, f0, f1, f2, t0, t1, t2, g, h):
    """v += h (F/m + g), w += h T/I for grain i (h = dt/2)."""
    v[i, 0] += h * (f0 + g[0])
    v[i, 1] += h * (f1 + g[1])
    v[i, 2] += h * (f2 + g[2])
    w[i, 0] += h * t0 * INV_INERTIA
    w[i, 1] += h * t1 * INV_INERTIA
    w[i, 2] += h * t2 * INV_INERTIA


def drift(i, x, v, dt, x_ref, half_skin2):
    """x += dt v for grain i; returns 1 if it is now more than skin/2 from where the neighbour
    list was built (a rebuild is due), else 0."""
    x[i, 0] += dt * v[i, 0]
    x[i, 1] += dt * v[i, 1]
    x[i, 2] += dt * v[i, 2]
    d0 = x[i, 0] - x_ref[i, 0]
    d1 = x[i, 1] - x_ref[i, 1]
    d2 = x[i, 2] - x_ref[i, 2]
    return 1 if d0 * d0 + d1 * d1 + d2 * d2 > half_skin2 else 0
