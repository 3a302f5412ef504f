"""Samplers: volume fraction by sphere-slab intersection, and the stress of eq. 8 against the
momentum balance (SPEC §6)."""

import math

import numpy as np
import pytest

from chuteflow import Simulation, preset
from chuteflow.analysis import average_windows, free_surface, momentum_balance
from chuteflow.measure import ContactLifetimes, ProfileSampler
from chuteflow.setup import build_chute, tilt


def test_volume_fraction_is_exact_sphere_slab_intersection():
    # One grain at z = 1.25 in a 5 x 5 box with 0.5 d bins: the exact caps (not centre counting).
    sim = Simulation.from_grains(np.array([[2.0, 2.0, 1.25]]), box=(5.0, 5.0), gravity=(0, 0, 0))
    sp = ProfileSampler(3.0, 0.5, 1)
    sp.sample(sim)
    vol = sp.windows[0]["phi"] * 25 * 0.5
    h = 0.25  # cap of height h in [0.75, 1.0] (and in [1.5, 1.75]): pi h^2 (3R - h) / 3
    cap = math.pi * h**2 * (3 * 0.5 - h) / 3
    assert vol[1] == pytest.approx(cap, rel=1e-12)
    assert vol[2] == pytest.approx(math.pi / 6 - 2 * cap, rel=1e-12)
    assert vol[3] == pytest.approx(cap, rel=1e-12)
    assert vol.sum() == pytest.approx(math.pi / 6, rel=1e-12)
    assert sp.windows[0]["coordination"].sum() == 0.0


def _settled_bed():
    cfg = preset(
        "quick",
        contact={"A": 0.0},
        geometry={"Lx": 5.0, "Ly": 5.0, "H": 8.0},
        run={"settle_max_time": 15.0, "settle_ke": 1e-7, "seed": 3},
    )
    sim, _ = build_chute(cfg)
    return sim


def _stress_vs_weight(sim, theta):
    sp = ProfileSampler(float(sim.positions[:, 2].max()) + 3.0, 1.0, 100)
    for _ in range(100):
        sim.run(20)
        sp.sample(sim)
    p = sp.windows[-1]
    rho = p["rho"]
    above = np.cumsum(rho[::-1])[::-1] - 0.5 * rho  # integral of rho from bin centre to top
    bulk = (p["phi"] > 0.5) & (p["z"] > 2.0)
    bulk[np.flatnonzero(bulk)[-1]] = False  # the bin under the surface is half empty
    th = math.radians(theta)
    return p, above, bulk, th


@pytest.mark.slow
def test_static_packing_stress_equals_weight_above_flat_and_tilted():
    sim = _settled_bed()
    p, above, bulk, th = _stress_vs_weight(sim, 0.0)
    assert bulk.sum() >= 4
    assert p["szz"][bulk] == pytest.approx(np.cos(th) * above[bulk], rel=0.03)
    assert np.abs(p["szx"][bulk]).max() < 0.01 * p["szz"][bulk].max()
    # Below the angle of repose the tilted bed comes to rest: then the traction on z-planes
    # carries the downslope weight, sigma_zx = -g sin(theta) int rho (eq. 8 sign convention).
    tilt(sim, 10.0)
    sim.run(100_000)
    assert sum(sim.kinetic_energy()) / sim.n < 1e-6
    p, above, bulk, th = _stress_vs_weight(sim, 10.0)
    assert p["szz"][bulk] == pytest.approx(np.cos(th) * above[bulk], rel=0.03)
    assert -p["szx"][bulk] == pytest.approx(np.sin(th) * above[bulk], rel=0.03)


def test_contact_stress_is_the_net_contact_force_above_each_plane_at_an_instant():
    # Method of planes (SPEC §6): at any instant, the contact stress summed over the bins above
    # a plane z0 equals sum_i F_i (z_i - z0)_+ (the force on the grains above z0, integrated over
    # the planes in between) -- exact, so branch sharing, sign and minimum image are all tested.
    rng = np.random.default_rng(4)
    side = 4
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    x = 0.96 * g + np.array([0.5, 0.5, 1.0]) + rng.uniform(-0.03, 0.03, g.shape)
    v = rng.normal(0, 0.3, x.shape)
    sim = Simulation.from_grains(x, velocities=v, angular_velocities=rng.normal(0, 1, x.shape),
                                 frozen=x[:, 2] < 1.2, box=(0.96 * side, 0.96 * side),
                                 gravity=(0.4, 0, -0.9), A=0.5)  # fmt: skip
    sim.run(300)  # contacts with history, grains across the periodic sides
    sim.backend.compute_forces()  # the law at this state, history held: what the sampler uses
    dz = 0.25
    sp = ProfileSampler(8.0, dz, 1)
    sp.sample(sim)
    w = sp.windows[0]
    area = (0.96 * side) ** 2
    z, f = sim.positions[:, 2], sim.forces
    for b0 in (6, 9, 14):
        z0 = b0 * dz
        up = np.clip(z - z0, 0.0, None)
        assert area * dz * w["szz_c"][b0:].sum() == pytest.approx(up @ f[:, 2], rel=1e-9)
        assert area * dz * w["szx_c"][b0:].sum() == pytest.approx(up @ f[:, 0], rel=1e-9)
    assert np.abs(f[:, 0]).max() > 1.0  # shear forces present: the x test is not vacuous


def test_the_contact_stress_splits_into_normal_forces_tangential_ones_and_the_gap_pull():
    # One pair at 40 deg above x, sliding past each other: its r^a (F.n) n^b summed over the
    # bins is the normal force's part exactly, the rest the tangential force's. Moved apart
    # into the cohesive well, it only pulls: all its stress is the gap's, and negative.
    u = np.array([math.cos(math.radians(40.0)), 0.0, math.sin(math.radians(40.0))])
    t = np.array([-u[2], 0.0, u[0]])
    for r, touching in ((0.995, True), (1.0 + 0.4 * 0.01, False)):
        x = np.array([[3.0, 3.0, 3.0], [3.0, 3.0, 3.0] + r * u])
        v = np.array([0.3 * t, -0.3 * t])
        sim = Simulation.from_grains(x, velocities=v, box=(8.0, 8.0), gravity=(0, 0, 0), A=0.5)
        sim.run(5)  # the tangential spring stretched (the law has no tangential damping)
        sim.backend.compute_forces()
        x = sim.positions
        sp = ProfileSampler(6.0, 0.25, 1)
        sp.sample(sim)
        w = sp.windows[0]
        vol = 64.0 * 0.25
        f, rij = sim.forces[0], x[0] - x[1]  # the force on grain 0 from grain 1, r_0 - r_1
        fr = f @ rij / (rij @ rij)
        want = {"xx": fr * rij[0] ** 2, "zz": fr * rij[2] ** 2, "xz": fr * rij[0] * rij[2]}
        for c, val in want.items():
            assert vol * w[f"s{c}_n"].sum() == pytest.approx(val, rel=1e-9)
            gap = vol * w[f"s{c}_g"].sum()
            assert gap == (0.0 if touching else pytest.approx(val, rel=1e-9))
        full = vol * w["sxz_c"].sum()
        if touching:  # the tangential force's part is what the normal one leaves
            tang = f - (f @ rij) / (rij @ rij) * rij
            assert full - want["xz"] == pytest.approx(rij[0] * tang[2], rel=1e-9)
            assert abs(rij[0] * tang[2]) > 1e-3 * abs(want["xz"])
        else:
            assert fr < 0 and want["zz"] < 0  # a pull: tension, negative (eq. 8)
            assert full == pytest.approx(want["xz"], rel=1e-9)


def test_a_run_resumed_from_before_the_stress_parts_keeps_its_windows_under_the_new_header(
        tmp_path):  # fmt: skip
    from chuteflow.measure import PROFILE_COLUMNS, read_profiles
    from chuteflow.measure.profiles import NEWER_COLUMNS

    sim = _settled_bed()
    sp = ProfileSampler(10.0, 1.0, 2, path=tmp_path / "profiles.csv")
    for _ in range(3):
        sim.run(10)
        sp.sample(sim)
    state = sp.state()
    # The file and checkpoint of a run from before the parts: their columns gone.
    old = [c for c in PROFILE_COLUMNS if c not in NEWER_COLUMNS]
    prof = read_profiles(tmp_path / "profiles.csv")
    rows = np.column_stack([prof[c] for c in old])
    (tmp_path / "profiles.csv").write_text(",".join(old) + "\n" + "\n".join(
        ",".join(f"{v:.10g}" for v in r) for r in rows) + "\n")  # fmt: skip
    state["prof_acc"] = state["prof_acc"][:, :21]
    back = ProfileSampler(10.0, 1.0, 2, path=tmp_path / "profiles.csv")
    back.restore(state)
    sim.run(10)
    back.sample(sim)  # closes the open window: the new columns NaN for it
    got = read_profiles(tmp_path / "profiles.csv")
    assert list(got) == list(PROFILE_COLUMNS) and set(got["window"]) == {0, 1}
    assert np.isnan(got["sxx_n"]).all() and np.allclose(got["szz_c"][:10], prof["szz_c"])
    assert np.isnan(got["fabric_n"]).all()
    assert np.isfinite(got["szz_c"]).all()


def test_contact_lifetime_of_a_binary_collision_matches_its_kinematics():
    # Centres within 1.01 d: approach 0.01 d at relative speed 1, the collision t_c, and the
    # separation at e_n: 0.01 + 4.9712e-3 + 0.01 / 0.88313 = 0.02629 tau.
    x = np.array([[5.0, 5.0, 5.0], [6.02, 5.0, 5.0]])
    v = np.array([[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0]])
    sim = Simulation.from_grains(x, v, box=(20.0, 20.0), gravity=(0, 0, 0))
    lt = ContactLifetimes(0.0, 10.0, 1e-4)
    for _ in range(500):
        sim.run(1)
        lt.sample(sim)
    assert lt.closed_durations == pytest.approx([0.02629], abs=2e-4)
    assert lt.open_durations.size == 0
    # First seen when the centres come within 1.01 d: 0.01 d closing at relative speed 1.
    assert lt.closed_starts == pytest.approx([0.01], abs=2e-4)
    # A checkpoint from before start times were kept restores them as unknown.
    old = {k: v for k, v in lt.state().items() if k != "lt_starts"}
    lt3 = ContactLifetimes(0.0, 10.0, 1e-4)
    lt3.restore(old)
    assert lt3.closed_durations == pytest.approx(lt.closed_durations)
    assert np.isnan(lt3.closed_starts).all() and lt3.closed_starts.size == 1
    lt3.restore(lt.state())
    assert lt3.closed_starts == pytest.approx(lt.closed_starts)
    # Outside the slab nothing is recorded; a contact open at the first sample is left out.
    lt2 = ContactLifetimes(6.0, 10.0, 1e-4)
    sim2 = Simulation.from_grains(x, v, box=(20.0, 20.0), gravity=(0, 0, 0))
    for _ in range(500):
        sim2.run(1)
        lt2.sample(sim2)
    assert lt2.closed_durations.size == 0
    edges, n = lt.histogram(0.01)
    assert n.sum() == 1 and n[2] == 1  # 0.02 < 0.0263 <= 0.03


def test_contact_lifetimes_keep_the_height_of_each_contact():
    # A head-on collision along a line 30 deg above x: the midpoint stays at 5 + 0.51 sin 30.
    u = np.array([math.cos(math.pi / 6), 0.0, math.sin(math.pi / 6)])
    x = np.array([[5.0, 5.0, 5.0], [5.0, 5.0, 5.0] + 1.02 * u])
    v = np.array([0.5 * u, -0.5 * u])
    zmid = 5.0 + 0.51 * 0.5
    for zlo, zhi, seen in ((-math.inf, math.inf, 1), (5.2, 5.3, 1), (5.0, 5.2, 0)):
        sim = Simulation.from_grains(x, v, box=(20.0, 20.0), gravity=(0, 0, 0))
        lt = ContactLifetimes(zlo, zhi, 1e-4)
        for _ in range(400):
            sim.run(1)
            lt.sample(sim)
        # The slab takes the midpoint (grain 1 at z = 5.0 lies outside 5.2-5.3; so does
        # grain 2 at 5.51).
        assert lt.closed_durations.size == seen
        if seen:
            assert lt.closed_durations == pytest.approx([0.02629], abs=2e-4)
            assert lt.closed_heights == pytest.approx([zmid], abs=1e-6)
        if zlo == -math.inf:
            bed = lt
    # Heights come back from a checkpoint, and as unknown from one written before they were
    # kept.
    lt2 = ContactLifetimes(-math.inf, math.inf, 1e-4)
    lt2.restore(bed.state())
    assert lt2.closed_heights == pytest.approx([zmid], abs=1e-6)
    old = {k: a for k, a in bed.state().items() if k not in ("lt_heights", "lt_zfirst")}
    lt2.restore(old)
    assert np.isnan(lt2.closed_heights).all() and lt2.closed_heights.size == 1
    # A head-on contact neither forms nor breaks off its line: both normals are u, pointing up
    # from grain 1 (the lower) to grain 2 whichever the list names first.
    assert bed.closed_births == pytest.approx(u[None, :], abs=1e-9)
    assert bed.closed_deaths == pytest.approx(u[None, :], abs=1e-9)
    lt2.restore(bed.state())
    assert lt2.closed_deaths == pytest.approx(u[None, :], abs=1e-9)
    assert np.array_equal(lt2.closed_pairs, [1])  # tags 0 and 1 of N = 2: 0 * 2 + 1
    old = {k: a for k, a in bed.state().items()
           if k not in ("lt_births", "lt_deaths", "lt_nfirst", "lt_nlast", "lt_pairs")}
    lt2.restore(old)
    assert lt2.closed_births.shape == (1, 3) and np.isnan(lt2.closed_births).all()
    assert np.array_equal(lt2.closed_pairs, [-1])


def test_slab_contacts_are_every_pair_in_range_with_its_midpoint_in_the_slab():
    # All pairs by brute force (minimum image) against the list's scan, which skips the rows
    # that cannot reach the slab (deposits.slab_row): thin slabs through the horizontal pairs'
    # midpoints (z = 2.5) and the vertical ones' (3.0), the top, and the whole bed.
    rng = np.random.default_rng(5)
    lattice = np.stack(np.meshgrid(*(np.arange(k) for k in (6, 6, 8)), indexing="ij"), -1)
    x = lattice.reshape(-1, 3) + 0.5 + rng.uniform(-0.01, 0.01, (288, 3))
    sim = Simulation.from_grains(x, box=(6.0, 6.0), gravity=(0, 0, 0))
    i, j = np.triu_indices(len(x), 1)
    d = x[i] - x[j]
    d[:, :2] -= 6.0 * np.rint(d[:, :2] / 6.0)
    close = (d**2).sum(axis=1) < 1.01**2
    zmid = x[i, 2] - 0.5 * d[:, 2]
    for zlo, zhi in ((2.3, 2.7), (2.95, 3.05), (7.4, 9.0), (-math.inf, math.inf)):
        want = close & (zlo <= zmid) & (zmid <= zhi)
        keys, z, rij = sim.backend.slab_contacts(zlo, zhi, 1.01**2)
        assert want.sum() >= 20
        assert np.array_equal(np.sort(keys), np.sort(i[want] * len(x) + j[want]))
        assert np.all((zlo <= z) & (z <= zhi))
        assert np.allclose(np.sort(np.abs(rij[:, 2])), np.sort(np.abs(d[want, 2])), atol=1e-12)


def test_contact_tracking_matches_a_plain_record_of_each_contact():
    # Contacts that come and go at random, in a random order each sample, through the
    # compiled merge and through a dictionary of open contacts kept by hand.
    rng = np.random.default_rng(11)
    dt, pool = 0.01, rng.choice(10_000, 80, replace=False)
    lt = ContactLifetimes(-math.inf, math.inf, dt)
    open_, closed, t_last = {}, [], -math.inf
    present = rng.random(80) < 0.5
    for s in range(60):
        t = s * dt
        present ^= rng.random(80) < 0.15
        now = rng.permutation(pool[present])
        z, rij = rng.uniform(0, 9, now.size), rng.normal(size=(now.size, 3))
        lt.add(t, now, z, rij)
        up = np.where((rij[:, 2] < 0) | ((rij[:, 2] == 0) & (rij[:, 0] < 0)), -1.0, 1.0)
        normals = rij * (up / np.sqrt((rij**2).sum(axis=1)))[:, None]
        seen = dict(zip(now.tolist(), zip(z, normals, strict=True), strict=True))
        for key in sorted(set(open_) - set(seen)):
            first, zf, nf, nl = open_.pop(key)
            if math.isfinite(first):
                closed.append((t_last - first + dt, first, zf, nf, nl, key))
        for key, (zk, nk) in seen.items():
            first, zf, nf, _ = open_.get(key, (t if s else -math.inf, zk, nk, None))
            open_[key] = (first, zf, nf, nk)
        t_last = t
    assert len(closed) > 100
    dur, start, zf, nf, nl, key = (np.array(c) for c in zip(*closed, strict=True))
    assert np.array_equal(lt.closed_durations, dur) and np.array_equal(lt.closed_starts, start)
    assert np.array_equal(lt.closed_heights, zf) and np.array_equal(lt.closed_pairs, key)
    assert np.allclose(lt.closed_births, nf, rtol=0, atol=1e-15)
    assert np.allclose(lt.closed_deaths, nl, rtol=0, atol=1e-15)
    still = sorted(k for k, v in open_.items() if math.isfinite(v[0]))
    assert np.array_equal(lt.open_pairs, still)
    assert np.array_equal(lt.open_starts, [open_[k][0] for k in still])
    assert np.allclose(lt.open_deaths, [open_[k][3] for k in still], rtol=0, atol=1e-15)


def test_a_glancing_collision_forms_upstream_and_turns_with_the_shear():
    # The upper grain catches the lower one up 0.8 d above its centre, as in a shear with v_x
    # rising with height: first seen behind it, the normal at 127 deg from +x. A binary
    # collision bounces the grains apart before the upper one gets by: last seen still
    # behind, the normal turned a little with the shear (towards 90 deg). One scan shared by
    # two trackers gives what each finds itself.
    b = 0.8
    x = np.array([[5.0, 5.0, 5.0], [5.0 - 0.7, 5.0, 5.0 + b]])
    v = np.array([[-0.25, 0.0, 0.0], [0.25, 0.0, 0.0]])
    sim = Simulation.from_grains(x, v, box=(20.0, 20.0), gravity=(0, 0, 0))
    lt, near, shared, near_shared = (ContactLifetimes(-math.inf, math.inf, 1e-3, r)
                                     for r in (1.01, 1.0, 1.01, 1.0))  # fmt: skip
    prof = ProfileSampler(12.0, 1.0, 300)  # the fabric, in one window of every sample
    for _ in range(300):
        sim.run(10)
        lt.sample(sim)
        near.sample(sim)
        prof.sample(sim)
        scan = sim.backend.slab_contacts(-math.inf, math.inf, 1.01**2)
        shared.sample(sim, scan)
        near_shared.sample(sim, scan)
    assert lt.closed_durations.size == 1 and near.closed_durations.size == 1
    n0, n1 = lt.closed_births[0], lt.closed_deaths[0]
    assert n0[2] > 0 and n1[2] > 0 and n0[0] < 0 and n1[0] < 0
    a0, a1 = (math.degrees(math.atan2(n[2], n[0])) for n in (n0, n1))
    assert a1 < a0 < a1 + 5.0
    # First seen within one sample of 1.01 d: its x-offset -sqrt(1.01^2 - 0.8^2) = -0.617 d.
    assert n0[0] * 1.01 == pytest.approx(-math.sqrt(1.01**2 - b**2), abs=0.01)
    assert abs(n0[1]) < 1e-12 and np.linalg.norm(n1) == pytest.approx(1.0)
    for a, c in ((lt, shared), (near, near_shared)):
        assert np.array_equal(a.closed_durations, c.closed_durations)
        assert np.array_equal(a.closed_births, c.closed_births)
        assert np.array_equal(a.closed_deaths, c.closed_deaths)
        assert np.array_equal(a.keys, c.keys) and np.array_equal(a.nlast, c.nlast)
    assert near.closed_durations[0] < lt.closed_durations[0]
    # The fabric counts the touching samples (1.0 d) in the midpoint's bin, 5.4 d up, per
    # sample and d^3 (a 20 x 20 d box); the normals lie in the x-z plane: xx + zz = 1 each.
    (win,) = prof.windows
    per = 300 * 20.0 * 20.0
    touching = win["fabric_n"].sum() * per
    assert touching == pytest.approx(near.closed_durations[0] / 1e-3, abs=1)
    assert win["fabric_n"][5] * per == pytest.approx(touching, rel=1e-12)
    assert (win["fabric_xx"][5] + win["fabric_zz"][5]) * per == pytest.approx(touching)
    assert win["fabric_xz"][5] < 0  # the normals lean back: x < 0 where z > 0


def _small_chute(theta, seed, H=18.0, engine=None):
    cfg = preset(
        "quick",
        contact={"A": 0.0},
        geometry={"Lx": 10.0, "Ly": 6.0, "H": H},
        run={"settle_max_time": 25.0, "settle_ke": 1e-5, "seed": seed},
        engine=engine or {},
    )
    sim, info = build_chute(cfg)
    assert info["settle_ke_per_grain"] < 1e-5
    tilt(sim, theta)
    return sim, info


def _measure(sim, info, theta, samples, every, window):
    sp = ProfileSampler(float(sim.positions[:, 2].max()) + 5.0, 1.0, window)
    ke = []
    for k in range(samples):
        sim.run(every)
        sp.sample(sim)
        if k % 50 == 0:
            ke.append(sum(sim.kinetic_energy()) / sim.n)
    prof = {k: np.concatenate([w[k] for w in sp.windows]) for k in sp.windows[0]}
    p = average_windows(prof, -np.inf, info["base_top"])
    h, _ = free_surface(p)
    return p, momentum_balance(p, theta, h), np.array(ke)


@pytest.mark.slow
def test_steady_chute_stress_obeys_momentum_balance_within_3_percent():
    # The check: a small chute (10 x 6 d, H = 12 d, A = 0, ~800 grains) flowing steadily
    # at 22 deg after 100 tau (KE per grain ~0.12), averaged over 30 tau: sigma_zz and
    # tau = -sigma_xz against g cos(theta) and g sin(theta) times the mass above, bin by bin,
    # from 1 d above the base to 2 d under the surface, with no inertia term. Measured: 0.2 %
    # and 0.7 % at most, the KE flat to 0.2 % over the 30 tau. (At 23 deg this bed is not
    # steady: realisations that differ by round-off gain 11 %, 27 % and 36 % KE over the 30 tau,
    # and the last is 3.5 % off without its inertia, 0.9 % with it.) At 22 deg it is near its
    # stop and its KE wanders too: this realisation, measured steady, is pinned by SPEC §4's
    # skin rule (engine.skin_frame = "fixed"), whose list rebuilds fix its round-off; the
    # default rule's realisation wanders by 50 % over these 30 tau.
    sim, info = _small_chute(22.0, seed=5, H=12.0, engine={"skin_frame": "fixed"})
    sim.run(1_000_000)
    p, mb, ke = _measure(sim, info, 22.0, samples=3000, every=100, window=500)
    assert ke.mean() > 0.05  # it flows (a bed at rest has ~1e-5) ...
    # ... steadily enough that its inertia cannot hide in the 3 %: the mean acceleration, from
    # the KE trend over the 30 tau (v ~ sqrt(2 KE)), under a tenth of it (0.3 % of g sin theta).
    rel = np.polyfit(np.arange(ke.size), ke, 1)[0] * ke.size / ke.mean()
    accel = 0.5 * abs(rel) * np.sqrt(2.0 * ke.mean()) / 30.0
    assert accel < 0.003 * np.sin(np.radians(22.0))
    assert mb["szz_max_rel_dev"] < 0.03
    assert mb["tau_max_rel_dev"] < 0.03


@pytest.mark.slow
def test_accelerating_chute_stress_obeys_momentum_balance_with_inertia():
    # A freshly failed bed at 26 deg, averaged over 2 tau: it accelerates down the slope and
    # breathes (its vertical momentum swings by ~0.04 N sqrt(g d) within 0.5 tau), so the stress
    # departs from the weight above by 5 % (sigma_zz) and 15 % (tau); with the inertia from the
    # sampled momentum at the span's ends, the balance holds (measured: 0.1 % and 1.3 %).
    sim, info = _small_chute(26.0, seed=5)
    sim.run(60_000)  # past the start-up transient (dilation, failure of the bed)
    p, mb, _ = _measure(sim, info, 26.0, samples=500, every=40, window=50)
    assert p.vx.max() > 0.5  # it flows
    assert mb["szz_inertial_max_rel_dev"] < 0.03
    assert mb["tau_inertial_max_rel_dev"] < 0.03
    # Without the inertia the balance is visibly off: the test can tell.
    assert mb["tau_max_rel_dev"] > 0.06
    assert mb["szz_max_rel_dev"] > 2 * mb["szz_inertial_max_rel_dev"]


def test_clusters_of_long_lived_contacts_span_a_static_packing_and_not_a_gas():
    from chuteflow.measure import ContactClusters

    sim = _settled_bed()
    cl = ContactClusters(interval=0.01, min_age=0.03, snapshot_every=5)
    for _ in range(10):
        cl.sample(sim)
        sim.run(100)
    assert cl.snapshots == 2  # at 0.04 and 0.09 tau: older than min_age
    flowing = int((~sim.frozen).sum())
    assert cl.grains == flowing
    sizes = np.array([s for _, s, _ in cl.rows])
    # A settled packing is one connected, lasting contact network.
    assert sizes.max() > 0.9 * flowing
    # Grains far apart touch nobody: no cluster.
    gas = Simulation.from_grains(np.array([[1.0, 1.0, 1.0], [3.0, 3.0, 3.0], [1.0, 3.0, 5.0]]),
                                 box=(5.0, 5.0), gravity=(0.0, 0.0, 0.0))  # fmt: skip
    cg = ContactClusters(interval=0.01, min_age=0.01, snapshot_every=2)
    for _ in range(4):
        cg.sample(gas)
        gas.run(100)
    assert cg.snapshots == 2 and cg.rows == []
