"""Engine: conservation laws, contact history across rebuilds and wrapping, determinism."""

import numba
import numpy as np
import pytest

from chuteflow import ConfigError, Simulation
from chuteflow.engine import BlowUpError


def gas(n_side=4, seed=1, speed=1.0):
    """A dense-ish cluster of grains on a jittered lattice with random velocities and spins."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(n_side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    x = 1.0 + 1.02 * g + rng.uniform(-0.005, 0.005, g.shape)
    v = rng.normal(0, speed, x.shape)
    w = rng.normal(0, 5 * speed, x.shape)
    return x, v, w


def energy(sim, kn, kt, A=0.0, l=0.01, rc=0.04):
    x, v, w = sim.positions, sim.velocities, sim.angular_velocities
    e = 0.5 * np.sum(v * v) + 0.5 * 0.1 * np.sum(w * w)
    d = x[:, None, :] - x[None, :, :]
    for a in range(2):
        if sim.periodic[a]:
            d[..., a] -= sim.box[a] * np.rint(d[..., a] / sim.box[a])
    r = np.sqrt((d**2).sum(-1))
    iu = np.triu_indices(len(x), 1)
    r = r[iu]
    delta = 1.0 - r
    e += 0.5 * kn * np.sum(np.where(delta > 0, delta, 0.0) ** 2)
    e += 0.5 * kt * np.sum(sim.pairs.hist**2)
    if A:
        e += np.sum(np.where(r < 1 + rc, -A * np.exp(-(delta**2) / l**2), 0.0))
    return e


def test_momentum_is_conserved_to_round_off_without_gravity_and_base():
    x, v, w = gas(5, seed=2)
    sim = Simulation.from_grains(x, v, w, box=(6.0, 6.0), gravity=(0, 0, 0), A=0.5)
    p0 = sim.velocities.sum(axis=0)
    sim.run(3000)
    p1 = sim.velocities.sum(axis=0)
    assert sim.contact_count() > 0
    assert np.abs(p1 - p0).max() < 1e-11 * np.abs(sim.velocities).sum()
    # The net contact force vanishes pair by pair.
    assert np.abs(sim.forces.sum(axis=0)).max() < 1e-9 * np.abs(sim.forces).sum()


def _energy_error(dt, mu, A):
    x, v, w = gas(4, seed=3, speed=0.5)
    kw = dict(gamma_n=0.0, gamma_t=0.0, mu=mu, A=A, dt=dt)
    sim = Simulation.from_grains(x, v, w, periodic=(False, False), gravity=(0, 0, 0), **kw)
    kt = 2.0 / 7.0 * 2e5
    e0 = energy(sim, 2e5, kt, A)
    steps = int(round(0.02 / dt))
    errs = []
    for _ in range(20):
        sim.run(steps // 20)
        errs.append(abs(energy(sim, 2e5, kt, A) - e0))
    return max(errs) / e0


@pytest.mark.parametrize("mu,A", [(0.0, 0.0), (100.0, 0.0), (0.0, 0.2)])
def test_energy_is_conserved_to_second_order_without_dissipation(mu, A):
    e1 = _energy_error(1e-4, mu, A)
    e2 = _energy_error(5e-5, mu, A)
    assert e1 < 2e-3
    # Velocity Verlet: the error falls as dt^2 (factor 4 for dt/2; allow 3 for noise).
    assert e2 < e1 / 3.0


def _pair_on_frozen(shift, skin):
    # A grain pressed (g_z = -10) onto a frozen one and pushed along x: friction high enough that
    # the contact sticks and rocks, so the tangential spring carries a history all along.
    g = 10.0
    x = np.array([[shift, 5.0, 1.0], [shift, 5.0, 1.0 + (1.0 - g / 2e5)]])
    v = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    return Simulation.from_grains(
        x, v, frozen=np.array([True, False]), box=(8.0, 10.0), gravity=(0.5, 0.0, -g),
        mu=10.0, skin=skin,
    )


def test_tangential_spring_survives_list_rebuild_and_periodic_wrap():
    steps = 1000
    ref = _pair_on_frozen(shift=4.0, skin=0.5).run(steps)  # no wrap, no rebuild
    many = _pair_on_frozen(shift=4.0, skin=0.002).run(steps)  # rebuilds often
    wrap = _pair_on_frozen(shift=8.0 - 0.003, skin=0.002).run(steps)  # crosses x = Lx
    assert ref.n_rebuilds == 1 and many.n_rebuilds > 5
    assert wrap.image_flags[1, 0] == 1 and wrap.positions[1, 0] < 1.0
    assert np.all(ref.pairs.hist[:, 0] != 0.0)
    ft_ref = ref.forces[1, 0]
    assert abs(ft_ref) > 1e-3  # a tangential spring force is present
    for other in (many, wrap):
        assert other.forces[1] == pytest.approx(ref.forces[1], rel=1e-9, abs=1e-12)
        assert other.torques[1] == pytest.approx(ref.torques[1], rel=1e-9, abs=1e-12)
        assert other.velocities[1] == pytest.approx(ref.velocities[1], rel=1e-9, abs=1e-12)


def test_results_do_not_depend_on_thread_count():
    x, v, w = gas(6, seed=4)
    out = []
    for threads in (1, numba.config.NUMBA_NUM_THREADS):
        sim = Simulation.from_grains(x, v, w, box=(7.0, 7.0), gravity=(0.3, 0, -1), A=0.3)
        sim.run(500, threads=threads)
        out.append((sim.positions, sim.velocities, sim.angular_velocities, sim.forces))
    for a, b in zip(out[0], out[1], strict=True):
        assert np.array_equal(a, b)



def test_touch_flags_and_histories_follow_the_contacts_as_they_open_and_close():
    # The pass sets each pair's flag in its distance loop and clears a history only where a pair
    # has just left contact: after every call, flag = (r < d) and no history off contact.
    x, v, w = gas(5, seed=5, speed=2.0)
    sim = Simulation.from_grains(x, v, w, box=(6.0, 6.0), gravity=(0.3, 0, -1), A=0.3)
    before, opened, closed = None, 0, 0
    for _ in range(12):
        sim.run(60)
        g, p = sim.grains, sim.pairs
        i = np.repeat(np.arange(sim.n), np.diff(p.row_start))
        d = g.x[i] - g.x[p.nbr]
        d -= sim.space.Lbox * np.rint(d * sim.space.inv_L)
        touching = (d * d).sum(axis=1) < 1.0
        assert np.array_equal(p.touch.astype(bool), touching)
        assert not np.any(p.hist[~touching])
        assert np.all(np.any(p.hist[touching] != 0.0, axis=1))
        a, b = np.minimum(g.tag[i], g.tag[p.nbr]), np.maximum(g.tag[i], g.tag[p.nbr])
        now = set(zip(a[touching].tolist(), b[touching].tolist(), strict=True))
        if before is not None:
            opened += len(now - before)
            closed += len(before - now)
        before = now
    assert opened > 10 and closed > 10, (opened, closed)  # the transitions were exercised


def test_force_chunks_reach_only_the_next_chunk_and_any_split_gives_the_same_forces():
    # A chute-like slab (periodic x, y; grains in cell order after the rebuild): chunk c's rows
    # may write to chunks c and c+1 only, so each grain's two accumulators have one writer each.
    from chuteflow.engine import cpu
    from chuteflow.engine.integrator import GATHER_KICK_DRIFT, GATHER_ONLY
    from chuteflow.engine.neighbor import reach_chunks
    from chuteflow.engine.space import min_image

    rng = np.random.default_rng(7)
    g = np.stack(np.meshgrid(np.arange(12), np.arange(6), np.arange(8), indexing="ij"), -1)
    x = 1.01 * g.reshape(-1, 3) + 0.5 + rng.uniform(-0.004, 0.004, (576, 3))
    v, w = rng.normal(0, 0.5, x.shape), rng.normal(0, 2, x.shape)
    sim = Simulation.from_grains(x, v, w, box=(12.12, 6.06), gravity=(0.4, 0, -0.9), A=0.4)
    sim.run(200)
    g, p, sp = sim.grains, sim.pairs, sim.space
    cs = p.chunk_start
    assert np.array_equal(cs, reach_chunks(sim.n, p.row_start, p.nbr))
    assert cs[0] == 0 and cs[-1] == sim.n and np.all(np.diff(cs) > 0) and cs.size > 4
    for c in range(cs.size - 1):
        rows = p.nbr[p.row_start[cs[c]] : p.row_start[cs[c + 1]]]
        end = cs[min(c + 2, cs.size - 1)]
        assert rows.size == 0 or (rows.min() >= cs[c] and rows.max() < end)
    # Forces from any number of parts (threads) are bit-identical; every chunk has one owner.
    def forces(parts, wrap):
        owner = cpu.chunk_owners(p.row_start, cs, p.touch, parts)
        assert owner.min() >= 0 and owner.max() < parts
        assert np.all(np.diff(owner) >= 0)  # contiguous runs: a slab per thread
        acc, hist = np.zeros((sim.n, 12)), p.hist.copy()
        f, t = np.zeros((sim.n, 3)), np.zeros((sim.n, 3))
        scratch = cpu.pass_scratch(p.row_start, cs, parts)
        ring = scratch[-1]  # each thread's sums, grain i at row i & (rows - 1)
        assert ring.shape[1] < sim.n // 2  # a ring, not a row per grain
        cpu.pair_pass(g.x, g.v, g.w, f, t, g.frozen, p.row_start, p.nbr, hist,
                      p.touch.copy(), wrap, cs, owner, acc, sp.Lbox, sp.inv_L,
                      sim.params, sim.gravity, GATHER_ONLY, g.x_ref, g.u_ref, 0.0, 0.0,
                      parts, scratch)  # fmt: skip
        # Every accumulator taken, the ring's and the slab ends' left zero for the next step.
        assert not acc.any() and not ring.any()
        return f, t, hist

    out = [forces(parts, p.wrap) for parts in (1, 2, 3, 7)]
    # The kick and drift done in the same pass round alike whichever thread takes a chunk.
    moved = []
    for parts in (1, 2, 3, 7):
        x, v, w = g.x.copy(), g.v.copy(), g.w.copy()
        owner = cpu.chunk_owners(p.row_start, cs, p.touch, parts)
        cpu.pair_pass(x, v, w, np.zeros((sim.n, 3)), np.zeros((sim.n, 3)), g.frozen,
                      p.row_start, p.nbr, p.hist.copy(), p.touch.copy(), p.wrap, cs,
                      owner, np.zeros((sim.n, 12)), sp.Lbox, sp.inv_L, sim.params,
                      sim.gravity, GATHER_KICK_DRIFT, g.x_ref, g.u_ref, 0.0, 0.0025, parts,
                      cpu.pass_scratch(p.row_start, cs, parts))  # fmt: skip
        moved.append((x, v, w))
    for m in moved[1:]:
        assert all(np.array_equal(a, b) for a, b in zip(m, moved[0], strict=True))
    assert not np.array_equal(moved[0][1], g.v)
    # Rows flagged as needing no periodic image (neighbor.wrapped_rows) give the forces of the
    # minimum image on every row, bit for bit; some rows do need it (grains on both faces).
    assert 0 < p.wrap.sum() < sim.n
    out.append(forces(2, np.ones_like(p.wrap)))
    for f, t, hist in out[1:]:
        assert np.array_equal(f, out[0][0]) and np.array_equal(t, out[0][1])
        assert np.array_equal(hist, out[0][2])
    assert np.abs(out[0][0]).max() > 1.0 and np.abs(out[0][2]).max() > 0  # contacts present
    # The same sums as pair by pair with the law (no chunks, no rings; summed in another order).
    f_ref, t_ref = np.zeros((sim.n, 3)), np.zeros((sim.n, 3))
    for i in range(sim.n):
        for k in range(p.row_start[i], p.row_start[i + 1]):
            j = p.nbr[k]
            d = min_image(g.x, i, j, sp.Lbox, sp.inv_L)
            law = cpu.contact_ij(i, j, k, *d, g.v, g.w, g.frozen, p.hist, sim.params, sim.dt)
            f_ref[i] += law[:3]
            f_ref[j] -= law[:3]
            t_ref[i] += law[3:6]
            t_ref[j] += law[3:6]
    assert np.allclose(out[0][0], f_ref, rtol=1e-12, atol=1e-9)
    assert np.allclose(out[0][1], t_ref, rtol=1e-12, atol=1e-9)
    # and pairs across chunk boundaries
    rs = p.row_start
    k_cross = [k for c in range(cs.size - 1) for k in range(rs[cs[c]], rs[cs[c + 1]])
               if p.nbr[k] >= cs[c + 1]]  # fmt: skip
    assert k_cross and np.abs(out[0][2][k_cross]).max() > 0

def test_public_arrays_keep_the_callers_order():
    x, v, w = gas(4, seed=5)
    sim = Simulation.from_grains(x, v, w, box=(6.0, 6.0), gravity=(0, 0, 0))
    # Before any step the positions come back as given even though grains are renumbered.
    assert np.allclose(sim.positions, np.mod(x, [6.0, 6.0, np.inf]))
    assert not np.array_equal(sim.grains.tag, np.arange(len(x)))
    assert np.array_equal(sim.velocities, v)


def test_contact_count_sees_a_head_on_contact():
    x = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.999], [4.0, 4.0, 4.0]])
    sim = Simulation.from_grains(x, box=(8.0, 8.0), gravity=(0, 0, 0))
    assert sim.contact_count() == 1  # no tangential history, still touching


def test_forces_exclude_gravity_and_vanish_for_isolated_grains():
    x = np.array([[1.0, 1.0, 1.0], [4.0, 4.0, 4.0]])
    sim = Simulation.from_grains(x, box=(8.0, 8.0), gravity=(0.2, 0.0, -1.0)).run(10)
    assert np.all(sim.forces == 0.0)
    assert sim.velocities[0] == pytest.approx([0.2 * 10 * 1e-4, 0.0, -10 * 1e-4])


def test_blow_up_is_diagnosed():
    x = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.9]])  # overlap 0.1 d
    sim = Simulation.from_grains(x, box=(8.0, 8.0), gravity=(0, 0, 0))
    with pytest.raises(BlowUpError, match="overlap 0.1000 d.*max_overlap"):
        sim.check()
    sim2 = Simulation.from_grains(x + [0, 0, 0.5], box=(8.0, 8.0), gravity=(0, 0, 0))
    sim2.grains.v[0, 0] = np.nan
    with pytest.raises(BlowUpError, match="NaN"):
        sim2.check()


def test_a_grain_fallen_through_the_base_stops_the_run():
    base = np.array([[x, y, 0.5] for x in np.arange(0.5, 4) for y in np.arange(0.5, 4)])
    x = np.vstack([base, [[2.0, 2.0, 3.0]], [[1.0, 1.0, -0.6]]])  # one above, one below
    frozen = np.arange(len(x)) < len(base)
    sim = Simulation.from_grains(x, box=(4.0, 4.0), frozen=frozen, gravity=(0.4, 0, -0.9))
    with pytest.raises(BlowUpError, match="1 grain fell through the base.*z = -0.60"):
        sim.check()
    low = int(np.flatnonzero(sim.grains.tag == len(x) - 1)[0])  # the list sorts the grains
    sim.grains.x[low, 2] = -0.4  # less than a diameter below the base: still at it
    sim.check()
    sim.set_gravity((0.0, 0.0, 1.0))  # gravity up: not a chute, nothing to judge
    sim.grains.x[low, 2] = -5.0
    sim.check()


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(kn=-1.0), "kn"),
        (dict(mu=-0.1), "mu"),
        (dict(dt=1e-3), "dt"),
        (dict(bogus=1.0), "bogus"),
        (dict(box=(2.0, 8.0)), "box"),
    ],
)
def test_from_grains_refuses_bad_input(kwargs, match):
    x = np.array([[1.0, 1.0, 1.0]])
    kw = dict(box=(8.0, 8.0))
    kw.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        Simulation.from_grains(x, **kw)


def test_from_grains_refuses_bad_shapes():
    with pytest.raises(ConfigError, match="positions"):
        Simulation.from_grains(np.zeros((3, 2)), box=(8.0, 8.0))
    with pytest.raises(ConfigError, match="velocities"):
        Simulation.from_grains(np.zeros((3, 3)), velocities=np.zeros((2, 3)), box=(8.0, 8.0))


def test_a_saved_state_continues_with_the_engine_it_is_loaded_with(tmp_path):
    x, v, w = gas(6, seed=5)
    sim = Simulation.from_grains(x, v, w, box=(7.0, 7.0), gravity=(0.3, 0, -1), A=0.3, skin=0.05)
    sim.run(200)
    sim.save(tmp_path / "s.npz")
    # The backend, the list's range and the kernels' parameters are made from these: an
    # assignment would leave them behind.
    for name, value in (("engine", sim.engine.model_copy(update={"skin": 0.3})),
                        ("contact", sim.contact), ("dt", 2e-4)):  # fmt: skip
        with pytest.raises(AttributeError):
            setattr(sim, name, value)
    same, _ = Simulation.load(tmp_path / "s.npz")
    wide, _ = Simulation.load(tmp_path / "s.npz", skin=0.3)
    assert same.engine == sim.engine and wide.engine.skin == 0.3
    assert wide.list_range == pytest.approx(same.list_range + 0.25)
    # The saved list reached 0.05 d beyond contact: the wider skin's list is rebuilt, longer.
    assert wide.n_rebuilds == same.n_rebuilds + 1 and wide.pairs.nbr.size > same.pairs.nbr.size
    same.run(300)
    wide.run(300)
    assert wide.n_rebuilds - 1 < same.n_rebuilds  # fewer rebuilds with the wider skin
    for key in ("positions", "velocities", "angular_velocities"):
        a, b = getattr(same, key), getattr(wide, key)
        assert np.allclose(a, b, rtol=1e-9, atol=1e-11), (key, np.abs(a - b).max())
    for bad, match in (({"device": "gpu"}, "device.*cpu"), ({"skin": -1.0}, "skin.*0"),
                       ({"colour": 1}, "colour")):  # fmt: skip
        with pytest.raises(ConfigError, match=match):
            Simulation.load(tmp_path / "s.npz", **bad)


def _sheared_gas(seed=3):
    # A gas of grains at random heights (no two closer than 1.05 d) over a frozen layer, in a
    # uniform shear: x velocity 4 z sqrt(g d) / d, little noise. Pairs keep coming within reach
    # (1.04 d) from beyond the list's (1.14 d) as the shear carries them past each other, and
    # the plain test rebuilds every ~3 steps (the top moves at 36 sqrt(g d)).
    rng = np.random.default_rng(seed)
    base = np.stack(np.meshgrid(np.arange(8), np.arange(8), indexing="ij"), -1).reshape(-1, 2)
    x = [np.column_stack([base + 0.5, np.full(len(base), 0.5)])]
    kept = x[0]
    while len(kept) < 64 + 300:
        p = rng.uniform([0, 0, 1.5], [8, 8, 9.0])
        d = kept - p
        d[:, :2] -= 8.0 * np.rint(d[:, :2] / 8.0)
        if (d**2).sum(1).min() > 1.05**2:
            kept = np.vstack([kept, p])
    frozen = np.arange(len(kept)) < 64
    v = rng.normal(0.0, 0.01, kept.shape)
    v[:, 0] += 4.0 * kept[:, 2]
    v[frozen] = 0.0
    return kept, v, frozen


def _unlisted_in_reach(sim):
    # Pairs closer than the interaction range (not both frozen) that the list lacks.
    g, p = sim.grains, sim.pairs
    d = g.x[:, None, :] - g.x[None, :, :]
    d -= sim.space.Lbox * np.rint(d * sim.space.inv_L)
    i, j = np.nonzero(np.triu((d**2).sum(-1) < sim.reach**2, 1))
    keep = ~(g.frozen[i] & g.frozen[j])
    listed = set(zip(np.repeat(np.arange(sim.n), np.diff(p.row_start)).tolist(), p.nbr.tolist(),
                     strict=True))  # fmt: skip
    return [(a, b) for a, b in zip(i[keep].tolist(), j[keep].tolist(), strict=True)
            if (a, b) not in listed]  # fmt: skip


def test_the_shear_frame_rebuilds_less_and_its_list_always_holds_every_pair_in_reach():
    x, v, frozen = _sheared_gas()
    runs = {}
    closest = np.inf  # how near the shear frame's test lets the bound come to the skin
    for frame in ("shear", "fixed"):
        sim = Simulation.from_grains(x, v, frozen=frozen, box=(8.0, 8.0), gravity=(0, 0, 0),
                                     skin_frame=frame)  # fmt: skip
        for _ in range(600):
            sim.run(1)
            assert not _unlisted_in_reach(sim), (frame, sim.step)
            if frame == "shear":
                g, p = sim.grains, sim.pairs
                s = (sim.step - sim.ref_step) * sim.dt
                e = g.x - g.x_ref
                e[:, 0] -= s * g.u_ref
                shear, base = p.frame
                E = max(np.sqrt((e**2).sum(1)).max(), s * base)
                bound = 2 * E + s * shear * (sim.reach + 2 * E)  # skin: |D_i - D_j| <= bound
                assert bound < sim.engine.skin
                closest = min(closest, sim.engine.skin - bound)
        runs[frame] = sim
    shear, fixed = runs["shear"], runs["fixed"]
    assert shear.pairs.frame[0] > 3.0  # the profile found the imposed shear (4 / tau)
    assert shear.n_rebuilds * 3 < fixed.n_rebuilds, (shear.n_rebuilds, fixed.n_rebuilds)
    assert closest < 0.01, closest  # rebuilt only as the bound neared the skin
    # The same flow either way, to round-off (the lists differ in time, not in what they hold).
    for key in ("positions", "velocities", "angular_velocities"):
        a, b = getattr(shear, key), getattr(fixed, key)
        assert np.allclose(a, b, rtol=1e-9, atol=1e-10), (key, np.abs(a - b).max())


def test_the_skin_test_without_a_frame_is_half_the_skin():
    from chuteflow.engine import cpu

    for since in (0, 7, 10**6):
        s, r2 = cpu.skin_test(np.array([0.1, 1.04, 0.0, 0.0]), since, 1e-4)
        assert r2 == 0.25 * 0.1**2 and s == since * 1e-4
    # A shear narrows it with time; past the frozen grains' own term it fails at once.
    _, r2a = cpu.skin_test(np.array([0.1, 1.04, 2.0, 0.0]), 100, 1e-4)
    _, r2b = cpu.skin_test(np.array([0.1, 1.04, 2.0, 0.0]), 200, 1e-4)
    assert r2b < r2a < 0.25 * 0.1**2
    assert cpu.skin_test(np.array([0.1, 1.04, 0.0, 100.0]), 100, 1e-4)[1] == -1.0
