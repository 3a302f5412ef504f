"""The contact law of SPEC §3 against analytic results."""

import math

import numpy as np
import pytest

from chuteflow import Simulation
from chuteflow.config import ContactConfig
from chuteflow.model import cohesive_potential_cpu, pair_force_cpu

DEF = ContactConfig()
PARAMS = dict(kn=DEF.kn, kt=DEF.kt_value, gamma_n=DEF.gamma_n, gamma_t=DEF.gamma_t, mu=DEF.mu)


def _crossing(t0, r0, t1, r1):
    return t0 + (1.0 - r0) * (t1 - t0) / (r1 - r0)


def collide(dt, frozen_partner=False, speed=1.0):
    """Head-on collision; returns (contact time, restitution) measured from the trajectory."""
    x = np.array([[5.0, 5.0, 5.0], [6.0 + 2 * speed * dt, 5.0, 5.0]])
    if frozen_partner:
        v = np.array([[0.0, 0.0, 0.0], [-speed, 0.0, 0.0]])
    else:
        v = np.array([[0.5 * speed, 0.0, 0.0], [-0.5 * speed, 0.0, 0.0]])
    sim = Simulation.from_grains(
        x, v, frozen=np.array([frozen_partner, False]), box=(20.0, 20.0), gravity=(0, 0, 0),
        dt=dt,
    )
    t_in = t_out = None
    r_prev, t_prev = 1.0 + 2 * speed * dt, 0.0
    for _ in range(int(0.02 / dt)):
        sim.run(1)
        p = sim.positions
        r = abs(p[1, 0] - p[0, 0])
        if t_in is None and r < 1.0:
            t_in = _crossing(t_prev, r_prev, sim.time, r)
        elif t_in is not None and r >= 1.0:
            t_out = _crossing(t_prev, r_prev, sim.time, r)
            break
        r_prev, t_prev = r, sim.time
    assert t_in is not None and t_out is not None, "the grains never separated"
    vel = sim.velocities
    e = (vel[1, 0] - vel[0, 0]) / speed
    return t_out - t_in, e


def test_binary_collision_time_and_restitution_match_analytic_at_default_dt():
    tc, e = collide(1e-4)
    assert DEF.collision_time(0.5) == pytest.approx(4.9712e-3, rel=1e-4)
    assert DEF.restitution(0.5) == pytest.approx(0.88313, rel=1e-5)
    assert tc == pytest.approx(4.9712e-3, rel=5e-3)
    assert e == pytest.approx(0.88313, rel=5e-3)


def test_binary_collision_converges_at_smaller_dt():
    tc, e = collide(1e-5)
    assert tc == pytest.approx(4.9712e-3, rel=5e-4)
    assert e == pytest.approx(0.88313, rel=5e-4)


def test_collision_against_frozen_grain_uses_full_mass():
    assert DEF.collision_time(1.0) == pytest.approx(7.036e-3, rel=1e-4)
    assert DEF.restitution(1.0) == pytest.approx(0.8387, rel=1e-4)
    tc, e = collide(1e-5, frozen_partner=True)
    assert tc == pytest.approx(7.036e-3, rel=5e-4)
    assert e == pytest.approx(0.8387, rel=5e-4)


def _force_along(r, A, l=0.01):
    """Force on i along n for two grains at rest at distance r (grain i at +r along x)."""
    out = pair_force_cpu(r, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.5,
                         DEF.kn, DEF.kt_value, 0.0, 0.0, 0.5, A, l, 4 * l, 1e-4)  # fmt: skip
    return out[0]


def test_cohesive_force_is_minus_gradient_of_gaussian_well():
    A, l = 0.7, 0.01
    h = 1e-7
    for r in np.linspace(1.0 + 1e-4, 1.0 + 3.9 * l, 25):  # in the gap: cohesion only
        dUdr = (cohesive_potential_cpu(r + h, A, l, 4 * l)
                - cohesive_potential_cpu(r - h, A, l, 4 * l)) / (2 * h)  # fmt: skip
        assert _force_along(r, A, l) == pytest.approx(-dUdr, rel=1e-6, abs=1e-9)
    # Beyond the range nothing acts.
    assert _force_along(1.0 + 4 * l + 1e-9, A, l) == 0.0


def test_cohesive_peak_force_is_85_78_A_at_d_plus_l_over_sqrt2():
    A, l = 1.0, 0.01
    r = np.linspace(1.0, 1.0 + 4 * l, 200001)
    f = np.array([_force_along(ri, A, l) for ri in r])
    k = int(np.argmin(f))
    assert -f[k] == pytest.approx(85.78, rel=1e-4)
    assert r[k] == pytest.approx(1.0 + l / math.sqrt(2), abs=2 * (r[1] - r[0]))
    assert ContactConfig(A=A).peak_cohesive_force() == pytest.approx(85.78, rel=1e-4)


def test_cohesion_is_repulsive_inside_overlap():
    # delta > 0: the Gaussian adds to the elastic repulsion (eq. 6).
    r = 1.0 - 0.005
    assert _force_along(r, 0.5) > _force_along(r, 0.0) > 0


@pytest.mark.parametrize("A", [0.0, 0.5])
def test_sliding_contact_holds_coulomb_limit(A):
    # Grain pressed into a frozen one with overlap 1e-3 and sliding tangentially at 0.5 v0.
    delta = 1e-3
    mu = 0.5
    kn = DEF.kn
    u = (0.0, 0.0, 0.0)
    fx = fz = 0.0
    for _ in range(200):
        fx, fy, fz, tx, ty, tz, *u = pair_force_cpu(
            0.0, 0.0, 1.0 - delta, 0.5, 0.0, 0.0, 0, 0, 0, *u, 1.0,
            kn, DEF.kt_value, 0.0, 0.0, mu, A, 0.01, 0.04, 1e-4,
        )  # fmt: skip
    fc = 2 * A * delta / 0.01**2 * math.exp(-(delta**2) / 0.01**2)
    fn = kn * delta + fc
    assert fz == pytest.approx(fn, rel=1e-12)
    assert abs(fx) == pytest.approx(mu * fn, rel=1e-12)
    assert fx < 0  # opposes the sliding
    # Torque on i: -(d/2) n x F_t with n = z, F_t = (fx, 0, 0): (0, -fx/2, 0).
    assert ty == pytest.approx(-0.5 * fx, rel=1e-12)
    assert tx == 0.0 and tz == 0.0


def test_sticking_contact_force_is_kt_times_displacement():
    # Below the Coulomb limit the tangential force is the spring, -kt u_t.
    delta, v, n = 1e-3, 0.01, 20
    u = (0.0, 0.0, 0.0)
    for _ in range(n):
        fx, _, fz, *_t, ux, uy, uz = pair_force_cpu(
            0.0, 0.0, 1.0 - delta, v, 0.0, 0.0, 0, 0, 0, *u, 1.0,
            DEF.kn, DEF.kt_value, 0.0, 0.0, 0.5, 0.0, 0.01, 0.04, 1e-4,
        )  # fmt: skip
        u = (ux, uy, uz)
    assert u[0] == pytest.approx(n * v * 1e-4, rel=1e-12)
    assert fx == pytest.approx(-DEF.kt_value * u[0], rel=1e-12)
    assert abs(fx) < 0.5 * fz


def test_rolling_without_slip_has_no_tangential_velocity():
    # Contact point velocity: v_ij - (d/2)(w_i + w_j) x n; grain i above j rolling at w = 2 v.
    v = 0.3
    out = pair_force_cpu(0.0, 0.0, 0.999, v, 0.0, 0.0, 0.0, 2 * v, 0.0, 0.0, 0.0, 0.0, 1.0,
                         DEF.kn, DEF.kt_value, 0.0, 0.0, 0.5, 0.0, 0.01, 0.04, 1e-4)  # fmt: skip
    assert out[0] == pytest.approx(0.0, abs=1e-12)
    assert out[6:] == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)


def test_cpu_exp_of_eq6_is_within_two_ulp_of_libm():
    # cpumath.exp_neg (the CPU's exp in eq. 6, vectorizable) against math.exp over the range the
    # well can ask for, densely where gap pairs and contacts sit (t = delta^2 / l^2 < 16 at
    # rc = 4 l), then out to where exp(-t) leaves the normal doubles.
    from numba import njit

    from chuteflow.cpumath import T_MAX, exp_neg

    @njit
    def ev(t):
        out = np.empty_like(t)
        for q in range(t.shape[0]):
            out[q] = exp_neg(t[q])
        return out

    rng = np.random.default_rng(3)
    t = np.concatenate([np.linspace(0.0, 16.0, 200_001), rng.uniform(0.0, T_MAX, 200_000),
                        [0.5 * math.log(2.0) * m for m in range(2044)]])  # fmt: skip
    t = t[t <= T_MAX]
    ref = np.array([math.exp(-s) for s in t])
    got = ev(t)
    assert got[0] == 1.0
    ulp = np.abs(got - ref) / np.spacing(ref)
    assert ulp.max() <= 2.0, (ulp.max(), t[np.argmax(ulp)])
    assert np.count_nonzero(ulp) > 0  # not math.exp itself: the comparison can fail
    tail = ev(np.array([T_MAX + 1e-9, 745.0, 1e6, np.inf, np.nan]))
    assert np.array_equal(tail[:4], np.zeros(4)) and np.isnan(tail[4])
