"""Cross-validation against LAMMPS gran/hooke/history on the same grains (skipped without the
optional ``lammps`` extra: pip install -e '.[lammps]')."""

import json
import math

import numpy as np
import pytest

from chuteflow import Simulation, cli, preset
from chuteflow.io import read_dump
from chuteflow.lammps import (
    export,
    input_deck,
    lammps_available,
    read_data,
    run_lammps,
    thermo_table,
    write_cohesion_table,
    write_data,
)
from chuteflow.measure import ProfileSampler
from chuteflow.setup import build_chute, tilt

pytestmark = pytest.mark.skipif(not lammps_available(), reason="LAMMPS (pip lammps) not installed")


def _both(sim: Simulation, tmp_path, steps: int, every: int):
    """KE and rotational KE of the flowing grains every ``every`` steps, in both engines."""
    g = float(np.linalg.norm(sim.gravity))
    theta = math.degrees(math.atan2(sim.gravity[0], -sim.gravity[2])) if g else 0.0
    tn, table = 0, None
    if sim.contact.A > 0:
        tn, _ = write_cohesion_table(sim.contact, tmp_path / "coh.table")
        table = "coh.table"
    write_data(sim, tmp_path / "s.data")
    deck = input_deck(sim.contact, sim.dt, theta, "s.data", steps, skin=sim.engine.skin,
                      table=table, table_n=tn, thermo_every=every, g=g)  # fmt: skip
    (tmp_path / "in.x").write_text(deck)
    run_lammps(tmp_path, "in.x")
    lmp = thermo_table(tmp_path / "log.lammps")
    ours = []
    for step in lmp[:, 0].astype(int):
        sim.run(step - sim.step)
        ours.append(sim.kinetic_energy())
    return np.array(ours), lmp[:, 1:3]


def _chute_state(A: float, cap: str) -> Simulation:
    cfg = preset("quick", contact={"A": A}, geometry={"Lx": 6.0, "Ly": 6.0, "H": 8.0},
                 run={"settle_max_time": 1.0, "seed": 2})  # fmt: skip
    sim, _ = build_chute(cfg)
    tilt(sim, 26.0)
    sim.run(2000)
    # The same grains, histories starting from zero in both engines.
    fresh = Simulation.from_grains(
        sim.positions, sim.velocities, sim.angular_velocities, frozen=sim.frozen,
        box=(6.0, 6.0), gravity=sim.gravity, A=A, coulomb_cap=cap,
    )  # fmt: skip
    return fresh


def test_binary_collision_matches_lammps(tmp_path):
    x = np.array([[3.0, 3.0, 3.0], [4.004, 3.05, 3.0]])  # oblique: normal and tangential parts
    v = np.array([[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0]])
    w = np.array([[0.0, 0.0, 3.0], [0.0, 0.0, -1.0]])
    sim = Simulation.from_grains(x, v, w, box=(8.0, 8.0), gravity=(0.0, 0.0, 0.0))
    ours, lmp = _both(sim, tmp_path, 300, 10)
    assert ours[:, 0] == pytest.approx(lmp[:, 0], rel=1e-10)
    assert ours[:, 1] == pytest.approx(lmp[:, 1], rel=1e-8, abs=1e-12)
    tc, e = sim.contact.collision_time(0.5), sim.contact.restitution(0.5)
    assert tc == pytest.approx(4.9712e-3, rel=1e-3) and e == pytest.approx(0.88313, rel=1e-3)


def test_flowing_grains_match_lammps_without_cohesion(tmp_path):
    sim = _chute_state(0.0, "total")
    ours, lmp = _both(sim, tmp_path, 500, 50)
    assert ours[:, 0] == pytest.approx(lmp[:, 0], rel=1e-6)
    assert ours[:, 1] == pytest.approx(lmp[:, 1], rel=1e-6)


def test_flowing_cohesive_grains_match_lammps_table_overlay(tmp_path):
    # With LAMMPS's convention for the Coulomb cap, the only difference left is the linear table
    # of the Gaussian well (spacing 2e-5 d: relative force error about (2e-5/l)^2/8 = 5e-7).
    sim = _chute_state(0.8, "lammps")
    ours, lmp = _both(sim, tmp_path, 500, 50)
    assert ours[:, 0] == pytest.approx(lmp[:, 0], rel=1e-5)
    assert ours[:, 1] == pytest.approx(lmp[:, 1], rel=1e-4)
    assert math.isfinite(ours[-1, 0])


def test_lammps_export_and_run_of_a_configuration(tmp_path):
    cfg = preset(
        "quick",
        contact={"A": 0.05},
        geometry={"Lx": 6.0, "Ly": 6.0, "H": 6.0},
        run={"theta": 24.0, "steps": 2000, "settle_max_time": 2.0, "seed": 4, "until": "steps"},
        output={"thermo_every": 500, "checkpoint_every": 1000, "dump_every": 1000,
                "profile_window": 5},
    )  # fmt: skip
    out = tmp_path / "lmp"
    assert cli.main(["lammps", "run", "-o", str(out), "--np", "1",
                     *[f"--set={k}" for k in ("contact.A=0.05", "geometry.Lx=6.0",
                       "geometry.Ly=6.0", "geometry.H=6.0", "run.theta=24.0", "run.steps=2000",
                       "run.settle_max_time=2.0", "run.seed=4", "output.thermo_every=500",
                       "output.checkpoint_every=1000", "output.dump_every=1000",
                       "output.profile_window=5")]]) == 0  # fmt: skip
    deck = (out / "in.chute").read_text()
    for line in ("pair_style hybrid/overlay gran/hooke/history", "fix frz base freeze",
                 "fix grav flow gravity 1 chute 24", "fix prof flow ave/chunk",
                 "neigh_modify delay 0 every 1 check yes exclude type 2 2"):  # fmt: skip
        assert line in deck, line
    # The exported state is chuteflow's set-up: LAMMPS's first thermo row is its energy.
    sim, _ = build_chute(cfg)
    tilt(sim, 24.0)
    th = np.genfromtxt(out / "thermo.csv", delimiter=",", names=True, dtype=None,
                       encoding=None)  # fmt: skip
    assert th["ke"][0] == pytest.approx(sim.kinetic_energy()[0], rel=1e-12)
    assert th["step"][-1] == 2000
    assert len(list((out / "dumps").glob("*.lammpstrj"))) == 3
    # chuteflow analyze works on the converted directory unchanged, and on the profile CSV.
    assert cli.main(["analyze", str(out)]) == 0
    s = json.loads((out / "analysis" / "summary.json").read_text())
    assert s["regime"] in ("no_flow", "steady", "unstable") and "stress_fit" not in s
    assert cli.main(["analyze", "--profile", str(out / "profile.csv"), "--theta", "24",
                     "--A", "0.05", "-o", str(out / "analysis2")]) == 0  # fmt: skip
    assert (out / "analysis2" / "summary.json").exists()


def test_lammps_export_without_cohesion_has_no_table(tmp_path):
    cfg = preset("quick", contact={"A": 0.0}, geometry={"Lx": 5.0, "Ly": 5.0, "H": 3.0},
                 run={"settle_max_time": 0.5})  # fmt: skip
    export(cfg, tmp_path)
    deck = (tmp_path / "in.chute").read_text()
    assert "table" not in deck.split("read_data")[1].split("neighbor")[0]
    assert not (tmp_path / "cohesion.table").exists()


def test_lammps_data_file_round_trips_into_chuteflow(tmp_path):
    sim = _chute_state(0.0, "total")
    write_data(sim, tmp_path / "s.data")
    back = read_data(tmp_path / "s.data", gravity=tuple(sim.gravity))
    assert np.allclose(back.positions, sim.positions, atol=1e-12)
    assert np.array_equal(back.velocities, sim.velocities)
    assert np.array_equal(back.angular_velocities, sim.angular_velocities)
    assert np.array_equal(back.frozen, sim.frozen)
    back.run(100)
    sim.run(100)
    assert back.kinetic_energy() == pytest.approx(sim.kinetic_energy(), rel=1e-12)


@pytest.mark.parametrize("A", [0.0, 0.05])
def test_small_chute_profiles_agree_with_lammps_within_statistical_error(tmp_path, A):
    """Both engines run 2 tau from the same flowing state; LAMMPS's dumps are binned by
    chuteflow's own sampler (identical binning). Error: the standard error of the bin means over
    the last 5 of 10 windows (0.2 tau each), combined in quadrature for the two runs. v_x is
    compared bin by bin at 4 sigma; phi as the bulk mean to 0.005, because its per-bin window
    errors understate the run-to-run spread (the layering of a bin persists within a run)."""
    cfg = preset("quick", contact={"A": A}, geometry={"Lx": 8.0, "Ly": 6.0, "H": 10.0},
                 run={"settle_max_time": 6.0, "settle_ke": 1e-4, "seed": 2})  # fmt: skip
    sim0, _ = build_chute(cfg)
    tilt(sim0, 27.0)
    sim0.run(10_000)
    sim = Simulation.from_grains(
        sim0.positions, sim0.velocities, sim0.angular_velocities, frozen=sim0.frozen,
        box=(8.0, 6.0), gravity=sim0.gravity, A=A, coulomb_cap="lammps",
    )  # fmt: skip
    steps, every = 20_000, 200
    write_data(sim, tmp_path / "s.data")
    tn, table = 0, None
    if A > 0:
        tn, _ = write_cohesion_table(sim.contact, tmp_path / "coh.table")
        table = "coh.table"
    deck = input_deck(sim.contact, sim.dt, 27.0, "s.data", steps, skin=0.1, table=table,
                      table_n=tn, thermo_every=steps)  # fmt: skip
    deck = deck.replace("thermo ", f"dump d all custom {every} d.*.txt id type x y z vx vy vz\n"
                        "thermo ", 1)  # fmt: skip
    (tmp_path / "in.x").write_text(deck)
    run_lammps(tmp_path, "in.x")
    zmax = float(sim.positions[:, 2].max()) + 4.0
    ours, theirs = ProfileSampler(zmax, 1.0, 10), ProfileSampler(zmax, 1.0, 10)
    for step in range(every, steps + 1, every):
        sim.run(every)
        ours.sample(sim)
        d = read_dump(tmp_path / f"d.{step}.txt")
        o = np.argsort(d["id"])
        x = np.column_stack([d["x"], d["y"], d["z"]])[o]
        v = np.column_stack([d["vx"], d["vy"], d["vz"]])[o]
        theirs.sample(Simulation.from_grains(x, v, frozen=d["type"][o] == 2, box=(8.0, 6.0),
                                             gravity=sim0.gravity, A=A))  # fmt: skip

    def stats(sp, key):
        a = np.array([w[key] for w in sp.windows[5:]])
        return a.mean(0), a.std(0, ddof=1) / math.sqrt(len(a))

    (pc, _), (pl, _) = stats(ours, "phi"), stats(theirs, "phi")
    bulk = (pc > 0.4) & (pl > 0.4)
    assert bulk.sum() >= 6
    assert pc[bulk].mean() == pytest.approx(pl[bulk].mean(), abs=0.005)
    (vc, ec), (vl, el) = stats(ours, "vx"), stats(theirs, "vx")
    assert vc[bulk].max() > 0.3  # it flows
    assert np.all(np.abs(vc - vl)[bulk] <= 4 * np.hypot(ec, el)[bulk] + 1e-3)
