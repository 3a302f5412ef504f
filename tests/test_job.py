"""The run job: configuration checks, set-up, checkpoints, resume, snapshots, determinism."""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_same_final_state, tiny, whole_and_resumed

from chuteflow import ConfigError, __version__, cli
from chuteflow.analyze import plug_text, snapshot
from chuteflow.config import PRESETS, load
from chuteflow.engine import BlowUpError, Simulation
from chuteflow.files import read_csv
from chuteflow.io import read_dump, read_segments, read_thermo
from chuteflow.measure import read_profiles
from chuteflow.runner import run_job
from chuteflow.setup import build_chute, tilt

# --- configuration ---------------------------------------------------------------------------


def test_defaults_are_the_papers_values():
    c = load(None, "paper-H100")
    assert (c.contact.kn, c.contact.kt_value, c.contact.gamma_n, c.contact.gamma_t) == (
        2e5, pytest.approx(2e5 * 2 / 7), 50.0, 0.0,
    )  # fmt: skip
    assert (c.contact.mu, c.contact.l, c.run.dt, c.geometry.Lx, c.geometry.Ly) == (
        0.5, 0.01, 1e-4, 40.0, 10.0,
    )  # fmt: skip
    assert c.geometry.n_flowing() == 42_000
    assert set(PRESETS) >= {"quick", "paper-H100", "paper-H200", "paper-H300"}


def test_quick_preset_plug_fits_inside_the_layer():
    import math

    c = load()
    th = math.radians(c.run.theta)
    w = c.contact.A * (1 - math.exp(-1)) / (c.contact.l * math.sin(th))  # eq. 11
    H = c.geometry.n_flowing() / (c.geometry.Lx * c.geometry.Ly * 0.55 * 6 / math.pi)
    # Eq. 11 is an upper bound: the measured plugs are 0.3-0.7 of it (0.3 in the steady quick
    # job), so the bed keeps a flowing layer under the plug even where eq. 11 takes 60 % of it.
    assert 0.15 * H < w < 0.7 * H
    # The main job runs until its regime is known, within a laptop's quarter of an hour (400 tau
    # of this bed take ~10 min on 2 cores).
    assert c.run.until == "steady" and c.run.max_time <= 400.0


@pytest.mark.parametrize(
    "text,match",
    [
        ("[contact]\nkn = -5\n", r"contact\.kn.*greater than 0"),
        ("[contact]\nmu = 200\n", r"contact\.mu.*le 100"),
        ("[contact]\nfoo = 1\n", r"contact\.foo: unknown key \(allowed in \[contact\]: kn, "),
        ("[contact]\nkN = 1\n", r"contact\.kN: unknown key; did you mean contact\.kn\?"),
        ("[geometry]\ntheta = 20\n",
         r"geometry\.theta: unknown key in \[geometry\]; it is run\.theta$"),
        ("[run]\ndt = 0.001\n", r"run\.dt = 0\.001 is above t_c/20"),
        ("[geometry]\nLy = 2.0\n", r"geometry\.Ly = 2 is too small"),
        ("[geometry]\nN = 10\nH = 5\n", r"give N .* or H .*not both"),
        ('preset = "nope"\n', r"unknown preset 'nope'"),
        ('[run]\nuntil = "steady"\naverage_time = 5\n', r"lifetime_time = 10 must be below"),
        ("[output]\nlifetime_probe_every = 5\n",
         r"output\.lifetime_probe_every = 5 tau: allowed 0 \(no probes\) or above output\."
         r"lifetime_time = 10"),
        ("[run\n", r"not valid TOML"),
    ],
)
def test_bad_configs_are_refused_with_the_key_and_range(tmp_path, text, match):
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load(p)


def test_cli_refuses_bad_config_before_any_work(tmp_path, capsys):
    rc = cli.main(["run", "--set", "contact.gamma_n=-1", "-o", str(tmp_path / "o")])
    assert rc == 2
    assert "contact.gamma_n" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_a_gpu_run_without_a_gpu_is_refused_before_its_directory_is_written(
        tmp_path, capsys, monkeypatch):  # fmt: skip
    # Refused after the directory's first files, the run could not be made again on the CPU
    # without --overwrite.
    import chuteflow.engine.cuda as gpu

    monkeypatch.setattr(gpu, "available", lambda: False)
    rc = cli.main(["run", "--device", "cuda", "-o", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "engine.device = 'cuda': no CUDA GPU or driver found" in err, err
    assert not (tmp_path / "o").exists()


def test_cli_bad_inputs_give_one_line_errors(tmp_path, capsys):
    # A missing config file, an output that cannot be made, a NaN, text in a profile CSV:
    # exit code 2 and one line that names the thing, no traceback.
    (tmp_path / "file").write_text("")
    bad_csv = tmp_path / "p.csv"
    bad_csv.write_text("z,phi,vx\n1.0,0.55,2.0\n2.0,0.55,abc\n")
    cases = [
        (["run", str(tmp_path / "none.toml"), "-o", str(tmp_path / "a")],
         "none.toml: no such configuration file"),
        (["run", "-o", str(tmp_path / "file" / "sub")], "file is not a directory"),
        (["run", "-o", "/proc/chuteflow-test/out"], "cannot make this directory"),
        (["config", "--set", "contact.kn=nan"], "contact.kn: Input should be a finite number"),
        (["analyze", "--profile", str(bad_csv), "--theta", "24", "-o", str(tmp_path / "an")],
         "line 3, column vx: 'abc' is not a number"),
    ]  # fmt: skip
    for argv, msg in cases:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err, (argv, err)
        assert len(err.strip().splitlines()) <= 2, err  # config errors list the key below


def test_config_round_trips_through_toml(tmp_path):
    c = tiny()
    p = tmp_path / "c.toml"
    p.write_text(c.to_toml())
    assert load(p) == c


# --- set-up ---------------------------------------------------------------------------------


def test_setup_gives_rough_base_and_settled_bed_without_overlaps():
    cfg = tiny()
    sim, info = build_chute(cfg)
    fr = sim.frozen
    x = sim.positions
    assert info["n_flowing"] == cfg.geometry.n_flowing() == np.count_nonzero(~fr)
    assert info["base_plugs"] == 0  # almost every base: the slice as it is
    # Base: about one diameter thick, about 1.1 grains per d^2 (a random packing's slice).
    assert x[fr, 2].min() >= 0.0 and x[fr, 2].max() < cfg.geometry.base_thickness
    assert 0.8 < fr.sum() / (cfg.geometry.Lx * cfg.geometry.Ly) < 1.5
    # Nothing has fallen through the base; overlaps are small.
    assert x[~fr, 2].min() > 0.5
    sim.check()
    tilt(sim, 30.0)
    assert sim.gravity == pytest.approx([0.5, 0.0, -np.sqrt(3) / 2])


def _square(n, spacing, z=0.5, missing=()):
    """A square layer of n x n base grains [d], less the sites ``missing`` (i, j)."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    keep = np.ones((n, n), bool)
    for m in missing:
        keep[m] = False
    return np.column_stack([(i[keep] + 0.5) * spacing, (j[keep] + 0.5) * spacing,
                            np.full(keep.sum(), z)])  # fmt: skip


def test_a_base_hole_a_grain_fits_through_is_found_and_plugged():
    from chuteflow.setup import base_exits, plug_base

    # Square layers: the gap between four grains spaced 1 d passes no grain; a missing site
    # leaves a gap with 1 d to its four neighbours, just wide enough; spaced 0.9 d it is not.
    for spacing, missing, exits in ((1.0, (), False), (1.0, [(2, 3)], True),
                                    (0.9, [(2, 3)], False), (1.0, [(0, 5)], True)):
        base = _square(6, spacing, missing=missing)
        L = 6 * spacing
        got = base_exits(base, L, L)
        assert (got.size > 0) == exits, (spacing, missing)
        if exits:  # at the missing site, across the periodic side for (0, 5)
            i, j = missing[0]
            d = got[:, :2] - [(i + 0.5) * spacing, (j + 0.5) * spacing]
            d -= L * np.round(d / L)
            assert np.abs(d).max() < 0.25 and (got[:, 2] == 0).all()
            plugged, n = plug_base(base, L, L)
            assert n == 1 and np.array_equal(plugged[:-1], base)
            assert np.abs(plugged[-1] - [(i + 0.5) * spacing, (j + 0.5) * spacing, 0.0]).max() \
                < 0.05
            assert base_exits(plugged, L, L).size == 0
        else:
            plugged, n = plug_base(base, L, L)
            assert n == 0 and plugged is base
    # The base a grain fell through (tests/data): its hole, and one grain closes it.
    path = Path(__file__).parent / "data" / "base_20x20_seed0.csv"
    base = np.loadtxt(path, delimiter=",", skiprows=5)
    exits = base_exits(base, 20.0, 20.0)
    assert exits.size and np.abs(exits[:, :2].mean(axis=0) - [9.7, 19.5]).max() < 1.0
    plugged, n = plug_base(base, 20.0, 20.0)
    assert n == 1 and base_exits(plugged, 20.0, 20.0).size == 0
    d = plugged[-1] - base
    d[:, :2] -= 20.0 * np.round(d[:, :2] / 20.0)
    assert np.sqrt((d**2).sum(axis=1)).min() > 1.0  # it touches none of the base's grains


def test_a_bed_that_did_not_settle_is_named(tmp_path, capsys):
    from chuteflow.io import ThermoWriter
    from chuteflow.runner import _pour

    for limit, warned in ((0.05, True), (10.0, False)):
        cfg = tiny(run={"settle_max_time": limit, "settle_ke": 0.01})
        thermo = ThermoWriter(tmp_path / f"thermo{limit}.csv")
        _, info = _pour(cfg, thermo, progress=False)
        thermo.close()
        err = capsys.readouterr().err
        assert (info["settle_ke_per_grain"] >= 0.01) == warned
        assert ("did not settle within run.settle_max_time" in err) == warned, err


def test_same_seed_same_run_and_different_seed_different_run():
    a, _ = build_chute(tiny())
    b, _ = build_chute(tiny())
    c, _ = build_chute(tiny(run={"seed": 8}))
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.velocities, b.velocities)
    assert a.positions.shape != c.positions.shape or not np.allclose(a.positions, c.positions)


def test_base_seed_changes_the_base_alone_and_the_pour_draws_what_it_drew(monkeypatch):
    import chuteflow.setup as setup

    monkeypatch.setattr(setup, "settle", lambda sim, *a, **k: 0.0)  # the states as poured
    a, _ = build_chute(tiny(run={"seed": 3}))
    same, _ = build_chute(tiny(run={"seed": 3, "base_seed": 3}))
    other, _ = build_chute(tiny(run={"seed": 3, "base_seed": 8}))
    own, _ = build_chute(tiny(run={"seed": 8}))
    assert np.array_equal(a.positions, same.positions)  # base_seed = seed: the run without it
    assert np.array_equal(a.velocities, same.velocities)
    fr = other.frozen
    assert np.array_equal(other.positions[fr], own.positions[own.frozen])  # seed 8's base
    assert not np.array_equal(other.positions[fr], a.positions[a.frozen])
    # seed 3's pour on it: the same sites, jitter and velocities, lifted with the base's top
    # (by 0 here, the packings not settled)
    x, y = other.positions[~fr], a.positions[~a.frozen]
    assert np.array_equal(x[:, :2], y[:, :2])
    lift = other.positions[fr, 2].max() - a.positions[a.frozen, 2].max()
    assert np.allclose(x[:, 2] - y[:, 2], lift, atol=1e-12)
    assert np.array_equal(other.velocities[~fr], a.velocities[~a.frozen])


# --- the job -------------------------------------------------------------------------------


def test_run_writes_series_checkpoint_and_snapshots(tmp_path):
    cfg = tiny()
    out = run_job(cfg, tmp_path / "r", progress=False)
    th = read_thermo(out / "thermo.csv")
    flow = th["phase"] == "flow"
    assert flow.sum() == cfg.run.steps // cfg.output.thermo_every
    assert np.all(np.isfinite(th["ke"]))
    for f in ("checkpoint.npz", "settled.npz", "final.npz", "final.lammpstrj", "config.toml"):
        assert (out / f).exists(), f
    dumps = sorted((out / "dumps").glob("*.lammpstrj"))
    assert len(dumps) == 3  # at the tilt and every 1500 steps
    d = read_dump(out / "final.lammpstrj")
    sim, _ = Simulation.load(out / "final.npz")
    assert np.allclose(np.column_stack([d["x"], d["y"], d["z"]]), sim.positions, atol=1e-8)
    assert np.allclose(np.column_stack([d["vx"], d["vy"], d["vz"]]), sim.velocities, atol=1e-8)
    assert set(np.unique(d["type"])) == {1.0, 2.0}
    # The run ends with its analysis (issue 3): summary with the paper's numbers, figures.
    summary = json.loads((out / "analysis" / "summary.json").read_text())
    assert summary["regime"] in ("no_flow", "steady", "unstable")
    assert summary["plug_thickness_eq11"] == pytest.approx(
        0.05 * (1 - math.exp(-1)) / (0.01 * math.sin(math.radians(24.0))))
    for f in ("profiles.png", "fits.png", "kinetic_energy.png", "profile_mean.csv"):
        assert (out / "analysis" / f).exists(), f
    assert set(summary["plug_density"]) >= {"phi_top", "phi_below", "jump", "jump_err"}
    assert 0 < summary["plug_history"]["block"] <= 10.0
    # The side view: the final state's grains within 1 d of the mid-plane in y, z above base.
    base_top = json.loads((out / "setup.json").read_text())["base_top"]
    snap = read_csv(out / "analysis" / "snapshot.csv")[1]
    y = np.mod(d["y"], cfg.geometry.Ly)
    near = np.abs(y - 0.5 * cfg.geometry.Ly) <= 1.0
    assert 0 < near.sum() < d["y"].size and snap["x"].size == near.sum()
    assert np.allclose(np.sort(snap["z"]), np.sort(d["z"][near] - base_top), atol=1e-5)
    assert snap["base"].sum() == np.count_nonzero(d["type"][near] == 2)
    assert np.all(snap["vx"][snap["base"] == 1] == 0) and np.all(np.diff(snap["y"]) >= 0)
    assert (out / "analysis" / "snapshot.png").stat().st_size > 1000
    # A run with no final state yet is drawn from its newest snapshot; one with none is not.
    part = tmp_path / "part"
    shutil.copytree(out / "dumps", part / "dumps")
    steps = sorted(int(f.name.split(".")[1]) for f in dumps)
    assert snapshot(part, base_top, cfg.geometry.Lx, cfg.geometry.Ly)["step"] == steps[-1]
    newest = part / "dumps" / f"dump.{steps[-1]}.lammpstrj"  # as LAMMPS leaves one mid-write
    newest.write_text(newest.read_text()[:-100])
    assert snapshot(part, base_top, cfg.geometry.Lx, cfg.geometry.Ly)["step"] == steps[-2]
    assert snapshot(tmp_path / "none", base_top, cfg.geometry.Lx, cfg.geometry.Ly) is None
    # The windows also as NetCDF, with units: the same numbers as profiles.csv.
    import xarray as xr

    prof = read_profiles(out / "profiles.csv")
    with xr.open_dataset(out / "analysis" / "profiles.nc", engine="scipy") as ds:
        assert ds["szz"].attrs["units"] == "m g/d^2" and ds["z"].attrs["units"] == "d"
        assert ds["phi"].shape == (np.unique(prof["window"]).size, ds.sizes["z"])
        assert np.array_equal(ds["vx"].values.ravel(), prof["vx"])
        assert np.array_equal(ds["t_end"].values, np.unique(prof["t_end"]))


def test_atomic_writes_get_the_mode_a_plain_open_would_give(tmp_path, monkeypatch):
    # Results on a shared cluster must be readable by the group, not mkstemp's 0600.
    from chuteflow import files

    monkeypatch.setattr(files, "_UMASK", 0o022)
    files.atomic_write_text(tmp_path / "summary.json", "{}")
    files.write_csv(tmp_path / "table.csv", {"a": [1.0]})
    files.atomic_savez(tmp_path / "state.npz", x=np.zeros(2))
    for f in ("summary.json", "table.csv", "state.npz"):
        assert (tmp_path / f).stat().st_mode & 0o777 == 0o644, f


def test_resume_is_bit_identical_to_an_uninterrupted_run(tmp_path):
    cfg = tiny()
    whole, cut = whole_and_resumed(cfg, tmp_path, stop_after=1500)
    assert_same_final_state(whole, cut)
    assert (whole / "thermo.csv").read_text() == (cut / "thermo.csv").read_text()
    prof = (whole / "profiles.csv").read_text()
    assert prof.count("\n") > 10 and prof == (cut / "profiles.csv").read_text()
    # segments.csv says what each process ran: the cut one ends at the checkpoint (flow step
    # 1000, not 1500) where the resume begins, and both together cover the whole run's steps.
    one, two = _segments(whole), _segments(cut)
    start = int(one[0]["step_from"])
    assert [r["how"] for r in one] == ["start"] and [r["how"] for r in two] == ["start", "resume"]
    assert [int(r["step_to"]) - start for r in two] == [1000, 3000]
    assert two[1]["step_from"] == two[0]["step_to"] and two[0]["step_from"] == str(start)
    assert float(two[1]["flow_time_from"]) == pytest.approx(1000 * cfg.run.dt)
    for r in (*one, *two):
        assert r["device"] == "cpu" and int(r["threads"]) >= 1 and r["processor"]
        assert r["chuteflow"].startswith(__version__) and r["numba"] and r["python"]
        assert float(r["grain_steps_per_s"]) > 0 and float(r["wall_s"]) >= 0
        assert r["skin_frame"] == "shear"
    # The list's rebuilds, in the segments of the cut run as in the whole one.
    assert sum(int(r["rebuilds"]) for r in two) == int(one[0]["rebuilds"]) > 0


def _segments(run_dir):
    rows = read_segments(run_dir)
    assert rows, run_dir
    return rows


def test_a_finished_run_extended_by_resume_equals_the_longer_run(tmp_path):
    short = tiny(run={"steps": 2000}, output={"lifetime_time": 0.05})
    longer = tiny(run={"steps": 3000}, output={"lifetime_time": 0.05})
    whole = run_job(longer, tmp_path / "whole", progress=False)
    run_job(short, tmp_path / "ext", progress=False)
    ext = run_job(longer, tmp_path / "ext", resume=True, progress=False)
    a, _ = Simulation.load(whole / "final.npz")
    b, _ = Simulation.load(ext / "final.npz")
    assert a.step == b.step
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.velocities, b.velocities)
    for f in ("thermo.csv", "profiles.csv", "contact_lifetimes.csv", "config.toml"):
        assert (whole / f).read_text() == (ext / f).read_text(), f
    assert [(r["how"], r["step_to"]) for r in _segments(ext)] == [
        ("start", _segments(ext)[1]["step_from"]), ("extend", str(b.step))]
    assert (ext / "analysis" / "summary.json").exists()
    with pytest.raises(ConfigError, match="differs"):  # shorter is not an extension
        run_job(short, tmp_path / "ext", resume=True, progress=False)


def test_a_failed_analysis_leaves_the_finished_run_and_says_why(tmp_path, monkeypatch):
    import sys

    import chuteflow.analyze

    def broken(*args, **kwargs):
        raise ValueError("no fit")

    # The analysis fails, or cannot even be imported (a module changed under a long run):
    # either way the run's files stand and analysis_error.txt says why.
    for name, patch in (("fit", lambda: monkeypatch.setattr(chuteflow.analyze, "analyze_run",
                                                             broken)),
                        ("import", lambda: monkeypatch.setitem(sys.modules, "chuteflow.analyze",
                                                               None))):  # fmt: skip
        patch()
        out = run_job(tiny(), tmp_path / name, progress=False)
        for f in ("final.npz", "thermo.csv", "profiles.csv", "contact_lifetimes.csv"):
            assert (out / f).exists(), (name, f)
        why = (out / "analysis_error.txt").read_text()
        assert ("ValueError: no fit" if name == "fit" else "chuteflow.analyze") in why, why
        assert not (out / "analysis" / "summary.json").exists()


def test_resume_refuses_a_changed_configuration(tmp_path):
    cfg = tiny()
    with pytest.raises(KeyboardInterrupt):
        run_job(cfg, tmp_path / "r", progress=False, stop_after=1000)
    with pytest.raises(ConfigError, match="differs"):
        run_job(tiny(contact={"A": 0.1}), tmp_path / "r", resume=True, progress=False)


def test_blow_up_stops_with_diagnosis_and_keeps_last_good_checkpoint(tmp_path, monkeypatch):
    cfg = tiny()
    calls = {"n": 0}
    real_check = Simulation.check

    def failing_check(self):
        if self.gravity[0] > 0:  # flowing (tilted)
            calls["n"] += 1
        if calls["n"] > 5:  # flow step 3000, after the checkpoint at flow step 2000
            raise BlowUpError("overlap 0.2000 d at grain 3")
        return real_check(self)

    monkeypatch.setattr(Simulation, "check", failing_check)
    with pytest.raises(BlowUpError):
        run_job(cfg, tmp_path / "r", progress=False)
    out = tmp_path / "r"
    assert "overlap 0.2000 d" in (out / "blowup.txt").read_text()
    sim, extra = Simulation.load(out / "checkpoint.npz")
    assert sim.step - int(extra["flow_start"]) == 2000
    assert not (out / "final.npz").exists()


def test_cli_run_and_resume(tmp_path):
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text(tiny(run={"steps": 1000}).to_toml())
    out = tmp_path / "o"
    assert cli.main(["run", str(cfg_path), "-o", str(out), "--quiet"]) == 0
    assert (out / "final.lammpstrj").exists()
    # Resume of a finished run does nothing more and keeps the result.
    assert cli.main(["run", "-o", str(out), "--resume", "--quiet"]) == 0
    # A used directory is not overwritten by accident.
    assert cli.main(["run", str(cfg_path), "-o", str(out), "--quiet"]) == 2
    assert cli.main(["run", str(cfg_path), "-o", str(out), "--quiet", "--overwrite"]) == 0


def test_analyze_a_run_still_going_and_a_chosen_window(tmp_path, capsys):
    out = run_job(tiny(output={"thermo_every": 100}), tmp_path / "r", progress=False)
    prof = read_profiles(out / "profiles.csv")
    wins = np.unique(prof["window"])
    assert wins.size >= 4
    # A run caught mid-write: its last window half out, the line in the writing cut short.
    live = tmp_path / "live"
    shutil.copytree(out, live)
    lines = (out / "profiles.csv").read_text().splitlines(keepends=True)
    per = int((prof["window"] == wins[0]).sum())
    (live / "profiles.csv").write_text("".join(lines[: 1 + per * (wins.size - 1) + per // 2])
                                       + lines[1][:7])  # fmt: skip
    th = (out / "thermo.csv").read_text()
    (live / "thermo.csv").write_text(th + th.splitlines()[-1][:5])
    got = read_profiles(live / "profiles.csv")
    assert np.array_equal(np.unique(got["window"]), wins[:-1])
    assert read_thermo(live / "thermo.csv")["ke"].size == read_thermo(out / "thermo.csv")["ke"].size
    assert cli.main(["analyze", str(live), "-o", str(tmp_path / "a")]) == 0
    # --window averages the windows ending in (t0, t1] and judges the regime there.
    t_end = np.unique(prof["t_end"])
    t0, t1 = float(t_end[-4]), float(t_end[-2])
    assert cli.main(["analyze", str(out), "--window", str(t0), str(t1), "-o",
                     str(tmp_path / "b")]) == 0  # fmt: skip
    s = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert s["averaged_windows"] == 2
    assert "--window" in s["regime_rule"]["rule"]
    # The window's KE with its error where it has one (2 windows here: too few blocks).
    rule, out_text = s["regime_rule"], capsys.readouterr().out
    err = rule["ke_per_grain_err"]
    assert (f"KE per grain over the window {rule['ke_per_grain']:.4g}"
            + (f" +- {err:.2g}" if err is not None else "") + " m g d\n") in out_text
    # The plug in words (the last analysis printed: this window's): thickness, error, edge,
    # how found, eq. 11 (0.05 (1 - 1/e) / (0.01 sin 24 deg) = 7.8 d for this tiny bed).
    plug = [line for line in out_text.splitlines() if line.startswith("plug: the top ")][-1]
    assert f"{s['plug_thickness']:.2f} +- {s['plug_thickness_err']:.2f} d of the " in plug
    assert f"{s['surface_height']:.1f} d bed" in plug and plug.endswith("eq. 11: 7.8 d")
    assert plug_text({}) == "plug: not measured"
    assert t0 <= s["steady_window"][0] < s["steady_window"][1] <= t1 + 1e-9
    capsys.readouterr()
    assert cli.main(["analyze", str(out), "--window", "900", "901", "-o", str(tmp_path)]) == 2
    assert "--window 900 901" in capsys.readouterr().err


def test_a_resumed_runs_progress_counts_only_its_own_steps(capsys):
    # Resumed at step 4 000 000, the bar starts there: 1 000 steps in 0.2 s are ~5e3 steps/s,
    # not the 4e6 steps before the resume over the same 0.2 s (tqdm rates past 0.1 s).
    import time
    from types import SimpleNamespace

    from chuteflow.operations import Progress

    p = Progress(1000, 5_000_000, 2500, enabled=True)
    run = SimpleNamespace(done=4_000_000, last_row={"ke_per_grain": 1.0},
                          sim=SimpleNamespace(time=400.0))  # fmt: skip
    time.sleep(0.2)
    p.act(run)
    time.sleep(0.2)
    run.done += 1000
    p.act(run)
    assert p.bar.n == 4_001_000 and p.bar.format_dict["rate"] < 1e6
    p.close(run)
    assert Progress(1000, 10, 1, enabled=False).bar is None
