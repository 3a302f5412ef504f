"""Sweeps on Dask and ``chuteflow paper``: validation, failures, resume, the smoke scale."""

import json
import math

import numpy as np
import pytest

from chuteflow import ConfigError, cli
from chuteflow.analysis import plug_eq11
from chuteflow.paper import PLANS, Result, claims
from chuteflow.paper.claims import depth_slope
from chuteflow.paper.members import HEIGHTS
from chuteflow.sweep import default_layout, load_sweep, make_sweep, member_status, read_table
from chuteflow.sweep import run_sweep as run_sweep_

TINY = {
    "geometry.Lx": 5.0, "geometry.Ly": 5.0, "geometry.H": 4.0, "run.steps": 1800,
    "run.until": "steps", "run.settle_max_time": 1.0, "output.thermo_every": 300,
    "output.checkpoint_every": 600, "output.dump_every": 0, "output.profile_window": 3,
    "output.lifetime_time": 0.05,
}  # fmt: skip


def _write(path, text):
    path.write_text(text)
    return path


def test_sweep_file_is_validated_before_any_work(tmp_path):
    f = _write(tmp_path / "s.toml", 'base = "quick"\n[grid]\n"contact.A" = [0.0, -1.0]\n')
    with pytest.raises(ConfigError, match=r"(?s)A=-1.*contact.A"):
        load_sweep(f)
    f = _write(tmp_path / "s.toml", 'base = "quick"\n[grid]\n"contact.A" = []\n')
    with pytest.raises(ConfigError, match="non-empty list"):
        load_sweep(f)
    f = _write(tmp_path / "s.toml", 'base = "quick"\nmembers = 3\n')
    with pytest.raises(ConfigError, match="unknown keys"):
        load_sweep(f)
    f = _write(tmp_path / "s.toml", 'base = "quick"\n[[member]]\nset = {"contact.bogus" = 1}\n')
    with pytest.raises(ConfigError, match="bogus"):
        load_sweep(f)
    assert not list(tmp_path.glob("*/"))  # nothing was created


def test_grid_members_are_named_by_their_varied_keys(tmp_path):
    f = _write(tmp_path / "s.toml", 'base = "quick"\n[set]\n"run.steps" = 10\n[grid]\n'
               '"contact.A" = [0.0, 0.05]\n"run.seed" = [1, 2]\n'
               '[[member]]\nname = "steep"\nstudies = ["theta"]\nset = {"run.theta" = 30.0}\n')
    sw = load_sweep(f)
    assert [m.name for m in sw.members] == ["A=0_seed=1", "A=0_seed=2", "A=0.05_seed=1",
                                            "A=0.05_seed=2", "steep"]  # fmt: skip
    assert sw.members[3].config.contact.A == 0.05 and sw.members[3].config.run.seed == 2
    assert sw.members[4].config.run.theta == 30.0 and sw.members[4].studies == ["theta"]
    assert all(m.config.run.steps == 10 for m in sw.members)
    # The written-out sweep reads back to the same members.
    g = _write(tmp_path / "back.toml", sw.to_toml())
    back = load_sweep(g)
    assert [(m.name, m.config) for m in back.members] == [(m.name, m.config) for m in sw.members]


def test_default_layout_fits_the_cores():
    import os

    cores = os.cpu_count() or 1
    for n in (1, 2, 5, 100):
        w, t = default_layout(n)
        assert w * t <= max(cores, 1) and 1 <= w <= n
    assert default_layout(10, threads=cores)[0] == 1


def test_failed_member_is_recorded_and_the_others_finish_on_a_dask_cluster(tmp_path):
    from dask.distributed import LocalCluster

    sw = make_sweep("quick", [
        {"set": {"contact.A": 0.0}},
        {"set": {"contact.A": 0.05}},
        {"name": "bad", "set": {"engine.max_overlap": 1e-6}},  # blows up at the first check
    ], TINY)  # fmt: skip
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None,
                      env={"NUMBA_NUM_THREADS": "1"}) as cluster:  # fmt: skip
        table = run_sweep_(sw, tmp_path, scheduler=cluster.scheduler_address, threads=1,
                           progress=False)  # fmt: skip
    rows = {r["member"]: r for r in read_table(table)}
    assert rows["bad"]["status"] == "failed" and "BlowUpError" in rows["bad"]["error"]
    assert (tmp_path / "members" / "bad" / "error.txt").exists()
    assert (tmp_path / "members" / "bad" / "blowup.txt").exists()
    for name in ("A=0", "A=0.05"):
        assert rows[name]["status"] == "done" and rows[name]["regime"] in (
            "no_flow", "steady", "unstable")  # fmt: skip
        assert (tmp_path / "members" / name / "analysis" / "summary.json").exists()


def test_killed_sweep_resumes_without_redoing_finished_members(tmp_path, monkeypatch):
    import chuteflow.runner as runner

    sw = make_sweep("quick", [{"set": {"contact.A": 0.0}}, {"set": {"contact.A": 0.05}}], TINY)
    real = runner.run_job

    def killed_in_second(cfg, outdir, **kw):  # the sweep is killed part way through member 2
        if cfg.contact.A > 0 and not kw.get("resume"):
            kw["stop_after"] = 600
        return real(cfg, outdir, **kw)

    monkeypatch.setattr(runner, "run_job", killed_in_second)
    with pytest.raises(KeyboardInterrupt):
        run_sweep_(sw, tmp_path, serial=True, progress=False)
    first, second = (tmp_path / "members" / m.name for m in sw.members)
    assert member_status(first)["status"] == "done"
    assert member_status(second)["status"] == "running"
    assert (second / "checkpoint.npz").exists()
    done_before = (first / "member.json").read_text()
    final_before = (first / "final.npz").stat().st_mtime_ns
    monkeypatch.setattr(runner, "run_job", real)
    table = run_sweep_(sw, tmp_path, workers=1, threads=1, progress=False)  # on Dask this time
    assert (first / "member.json").read_text() == done_before  # not run again
    assert (first / "final.npz").stat().st_mtime_ns == final_before
    st = member_status(second)
    assert st["status"] == "done" and st["resumed"] is True
    assert [r["status"] for r in read_table(table)] == ["done", "done"]
    # The resumed member ends where an uninterrupted run of it ends, bit for bit.
    real(sw.members[1].config, tmp_path / "straight", progress=False, analyze=False)
    a, b = np.load(second / "final.npz"), np.load(tmp_path / "straight" / "final.npz")
    assert np.array_equal(a["x"], b["x"]) and np.array_equal(a["v"], b["v"])


def test_sweep_refuses_a_directory_run_with_another_configuration(tmp_path):
    sw = make_sweep("quick", [{"name": "one", "set": {"contact.A": 0.0}}], TINY)
    run_sweep_(sw, tmp_path, serial=True, progress=False)
    changed = make_sweep("quick", [{"name": "one", "set": {"contact.A": 0.0,
                                                           "run.steps": 1200}}], TINY)
    with pytest.raises(ConfigError, match="another configuration"):
        run_sweep_(changed, tmp_path, serial=True, progress=False)


def test_sweep_that_runs_longer_extends_its_finished_members(tmp_path):
    sw = make_sweep("quick", [{"name": "one", "set": {"contact.A": 0.0}}], TINY)
    run_sweep_(sw, tmp_path, serial=True, progress=False)
    longer = make_sweep("quick", [{"name": "one", "set": {"contact.A": 0.0}}],
                        {**TINY, "run.steps": 2400})  # fmt: skip
    run_sweep_(longer, tmp_path, serial=True, progress=False)
    st = member_status(tmp_path / "members" / "one")
    assert st["status"] == "done" and st["resumed"] is True
    from chuteflow.engine import Simulation

    sim, extra = Simulation.load(tmp_path / "members" / "one" / "final.npz")
    assert sim.step - int(extra["flow_start"]) == 2400


def test_paper_plans_validate_and_keep_w_over_H():
    for pl in PLANS.values():
        sw = pl.sweep()
        assert len({m.name for m in sw.members}) == len(sw.members)
        for study in ("phase", "A", "theta", "H", "kn"):
            assert any(study in m.studies for m in sw.members), (pl.scale, study)
    lap = PLANS["laptop"]
    for a_lap, a_paper in lap.paper_A.items():  # SPEC §8: eq. 11's w/H as at H = 300, 22 deg
        assert plug_eq11(a_lap, 0.01, lap.ref_theta) / 24.0 == pytest.approx(
            plug_eq11(a_paper, 0.01, 22.0) / 300.0, rel=2e-3)  # fmt: skip
    # The laptop's members run until steady; the A ramp continues two members from their
    # neighbours, the theta series at A = 0.025 and 0.05 the A study's 25 deg flows (a point's
    # own "from", across studies); parents run first, the phase diagram starts from rest.
    sw = lap.sweep()
    by = {m.name: m for m in sw.members}
    assert all(m.config.run.until == "steady" for m in sw.members)
    cont = {m.name: m.start_from for m in sw.members if m.start_from}
    steeper = {f"th{th}_A{a}_H24_s1_fromth25": p for a, p in (
        ("0.025", "th25_A0.025_H24_s1_fromA0"), ("0.05", "th25_A0.05_H24_s1"))
        for th in (26, 27)}  # fmt: skip
    assert cont == {"th25_A0.025_H24_s1_fromA0": "th25_A0_H24_s1",
                    "th25_A0.075_H24_s1_fromA0.05": "th25_A0.05_H24_s1", **steeper}
    assert not any("phase" in by[name].studies for name in cont)
    assert by["th25_A0.025_H24_s1_fromA0"].config.contact.A == 0.025
    m = by["th27_A0.025_H24_s1_fromth25"]
    assert (m.config.run.theta, m.config.contact.A, m.studies) == (27.0, 0.025, ["theta"])
    order = [m.name for m in sw.members]
    assert all(order.index(p) < order.index(c) for c, p in cont.items())
    full = PLANS["full"].sweep()
    assert all(m.config.engine.device == "cuda" for m in full.members)
    assert {m.config.geometry.N for m in full.members} == {42_000, 83_000, 125_000}
    assert max(m.config.run.steps for m in full.members) == 10_000_000


def test_a_plan_point_continues_only_a_member_planned_before_it():
    from dataclasses import replace

    lap = PLANS["laptop"]
    orphan = {"points": [{"run.theta": 28.0, "contact.A": 0.2, "from": {"run.theta": 25.0}}]}
    with pytest.raises(ConfigError, match="run.theta = 28.0 continues 25.0"):
        replace(lap, studies={**lap.studies, "theta": orphan}).sweep()


def test_committed_sweep_files_are_the_plans():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "sweeps"
    for scale in ("laptop", "full"):
        plan_sw = PLANS[scale].sweep()
        file_sw = load_sweep(root / f"paper-{scale}.toml")
        assert [(m.name, m.config, m.studies, m.start_from) for m in file_sw.members] == [
            (m.name, m.config, m.studies, m.start_from) for m in plan_sw.members]  # fmt: skip


def test_every_committed_sweep_file_loads_and_validates():
    # A sweep file the README names must still run: load_sweep validates every member.
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "sweeps"
    files = sorted(root.glob("*.toml"))
    assert len(files) >= 7 and root / "kn-soft.toml" in files
    for f in files:
        sw = load_sweep(f)
        assert sw.members, f.name
        assert len({m.name for m in sw.members}) == len(sw.members), f.name


def test_committed_plug_step_sweep_loads_and_holds_the_earlier_quick_presets():
    from pathlib import Path

    from chuteflow.config import preset

    sw = load_sweep(Path(__file__).resolve().parents[1] / "sweeps" / "plug-step.toml")
    byname = {m.name: m.config for m in sw.members}
    # The quick preset its runs were made on: 20 x 10 x 36 d, 24 deg, A = 0.08.
    earlier = preset("quick", contact={"A": 0.08}, geometry={"Lx": 20.0, "Ly": 10.0, "H": 36.0},
                     run={"theta": 24.0})  # fmt: skip
    long = byname["quick_500tau"]
    assert long.run.steps == 5_000_000
    assert (long.contact, long.geometry, long.run.theta) == (earlier.contact, earlier.geometry,
                                                             earlier.run.theta)  # fmt: skip
    assert byname["H24_A0"].run.steps == 1_500_000 and byname["H24_A0"].run.theta == 24.0
    # The second seed of the 30 deg quick job of 2026-12-14 (10 x 10 x 48 d, A = 0.2, 150 tau).
    quick2 = preset("quick", contact={"A": 0.2}, geometry={"Lx": 10.0, "Ly": 10.0, "H": 48.0},
                    run={"theta": 30.0, "steps": 1_500_000, "seed": 2, "until": "steps"})
    s2 = byname["th30_A0.2_H48_L10_seed2_150tau"]
    assert (s2.contact, s2.geometry, s2.run) == (quick2.contact, quick2.geometry, quick2.run)
    assert byname["th22_A0.1_H60_L10"].geometry.H == 60.0


def _fake(results):
    """Results with made-up summaries, to check that the claims' verdicts can fail."""
    members = [{"set": over, "studies": studies} for over, studies, _ in results]
    sw = make_sweep("quick", members)
    return [Result(m, None, "done", s) for m, (_, _, s) in zip(sw.members, results, strict=True)]


def test_claims_verdicts_follow_the_numbers():
    pl = PLANS["laptop"]
    l, th = 0.01, pl.ref_theta

    def a_member(A, w, frac):
        return ({"contact.A": A, "run.theta": th}, ["A"],
                {"plug_thickness": w, "plug_thickness_err": 0.5, "regime": "steady",
                 "surface_height": 24.0,
                 "modified_bagnold": {"h": 23.0 - w, "h_err": 0.2, "h_from": "fit"},
                 "contact_lifetimes": {"fraction_longer_than_0.3tau": frac}})  # fmt: skip

    linear = [a_member(a, 0.6 * plug_eq11(a, l, th), f) for a, f in
              ((0.0, 0.01), (0.03, 0.02), (0.06, 0.04), (0.09, 0.08))]  # fmt: skip
    got = claims(_fake(linear), pl)
    c = {x.claim[:4]: x.verdict for x in got}
    assert c["(i) "] == "held" and c["(v) "] == "held"
    # The law's yield point, 1 d below the threshold's w here, is reported beside it.
    assert f"A=0.06: {1.0 + 0.6 * plug_eq11(0.06, l, th):.1f}+-0.2" in got[0].context
    above = [a_member(a, 1.5 * plug_eq11(a, l, th) + 1, 0.01) for a in (0.0, 0.03, 0.06, 0.09)]
    c = {x.claim[:4]: x.verdict for x in claims(_fake(above), pl)}
    assert c["(i) "] == "not held" and c["(v) "] == "not held"
    # With the survival in the summaries, (v) reads it and its errors: a rise within them is
    # not held, one of many sigma is.
    for s_hi, err, verdict in ((0.45, 0.05, "not held"), (0.79, 0.005, "held")):
        surv = [a_member(a, 0.6 * plug_eq11(a, l, th), 0.01) for a in (0.0, 0.09)]
        for (_, _, summ), v in zip(surv, (0.40, s_hi), strict=True):
            summ["contact_lifetimes"].update({"survival_0.3tau": v, "survival_0.3tau_err": err})
        got = claims(_fake(surv), pl)[4]
        assert got.verdict == verdict and "Kaplan-Meier" in got.numbers, got

    def ph(theta, A, regime):
        return ({"run.theta": theta, "contact.A": A}, ["phase"], {"regime": regime})

    good = [ph(20, 0, "no_flow"), ph(20, 0.1, "no_flow"), ph(24, 0, "steady"),
            ph(24, 0.1, "no_flow"), ph(28, 0, "unstable"), ph(28, 0.1, "steady")]  # fmt: skip
    assert claims(_fake(good), pl)[5].verdict == "held"
    bad = [ph(20, 0, "unstable"), ph(20, 0.1, "steady"), ph(28, 0, "no_flow"),
           ph(28, 0.1, "no_flow")]  # fmt: skip
    assert claims(_fake(bad), pl)[5].verdict == "not held"


def test_claim_ii_tells_a_plug_independent_of_depth_from_one_that_scales_with_it():
    pl = PLANS["laptop"]

    def bed(H, w, err):
        return ({"geometry.H": H}, ["H"],
                {"plug_thickness": w, "plug_thickness_err": err, "regime": "steady",
                 "surface_height": H - 1.0,
                 "modified_bagnold": {"h": H - 1.0 - w, "h_err": 0.2, "h_from": "fit"}})

    def verdict(ws, err):
        c = next(c for c in claims(_fake([bed(H, w, err) for H, w in ws]), pl)
                 if c.claim.startswith("(ii)"))  # fmt: skip
        return c.verdict, c.numbers

    depths = (16.0, 24.0, 36.0)
    v, numbers = verdict([(H, 2.0) for H in depths], 0.2)
    assert v == "held" and "independent of depth" in numbers, numbers
    # A plug a fifth of the depth: at errors of 2 d one mean fits it (p = 0.36, which the
    # chi^2 test alone called held), and the slope excludes neither; at 0.2 d it grows.
    scaled = [(H, 0.2 * (H - 1.0)) for H in depths]
    v, numbers = verdict(scaled, 2.0)
    assert v == "inconclusive" and "p = 0.36" in numbers, numbers
    v, numbers = verdict(scaled, 0.2)
    assert v == "not held" and "grows with depth" in numbers, numbers
    assert depth_slope([15.0, 23.0, 35.0], [3.0, 4.6, 7.0], [0.2] * 3)["scaling_slope"] == 0.2


def test_claim_iii_reads_omega_against_theta_with_its_errors():
    pl = PLANS["laptop"]

    def member(theta, A, om, studies):
        return ({"run.theta": theta, "contact.A": A}, studies,
                {"regime": "steady", "omega": dict(zip(HEIGHTS, om, strict=True)),
                 "omega_err": dict(zip(HEIGHTS, [0.1 * o for o in om], strict=True)),
                 "modified_bagnold": {"kappa": 10.0, "kappa_err": 2.0, "beta": 40 - theta,
                                      "beta_err": 0.5},
                 "stress_fit": {"omega": {"h/2": 2 * om[1]}, "omega_err": {"h/2": 0.5}},
                 "bagnold": {"kappa": 30.0}})  # fmt: skip

    def series(fall):
        out = [member(25.0, 0.025, (1.0, 2.0, 3.0), ["A"])]
        for th in (25.0, 26.0, 27.0):
            k = (th - 24.0) if not fall else 1.0 / (th - 24.0)
            both = ["theta", "A"] if th == 25.0 else ["theta"]
            out.append(member(th, 0.05, (4 * k, 5 * k, 6 * k), both))
        return out

    falling = series(fall=True)
    # One member's law moved within its window by more than twice the drift's error.
    # (Omega at 0 "moved" by round-off does not count: not beyond Omega's own error.)
    for (_, _, summ), d in zip(falling, ((3.0, 1.0), (0.5, 1.0), (0.2, 0.01)), strict=False):
        summ["jackknife"] = {"drift": {"omega.h/2": d[0]}, "drift_err": {"omega.h/2": d[1]}}
    held = next(c for c in claims(_fake(falling), pl) if c.claim.startswith("(iii)"))
    assert "the law still moving within the window" in held.context
    assert "in 1 of 3: theta=25_A=0.025 +3+-1." in held.context
    assert held.verdict == "held", held.numbers
    assert "Omega falls with theta in 100 % of the 3" in held.numbers
    assert "3 beyond 2" in held.numbers
    # Beside Omega, its two terms against theta (the paper's reason for the fall acts on beta).
    assert "A=0.05, theta 25, 26, 27: beta 15+-0.5, 14+-0.5, 13+-0.5; kappa 10+-2" in held.context
    assert "Omega(h/2) from the measured stress's fit 10+-0.5, 5+-0.5, 3.33+-0.5" in held.context
    rises = next(c for c in claims(_fake(series(fall=False)), pl) if c.claim.startswith("(iii)"))
    assert rises.verdict == "partly held" and "in 0 % of the 3" in rises.numbers

    # A Bingham-like member (kappa within its errors of 0) has only a lower bound on Omega: it
    # keeps its rank where the bound lies above every value at smaller A, and only then.
    def bingham(A, lo):
        over, studies, s = member(25.0, A, (1.0, 1.0, 1.0), ["A"])
        s["modified_bagnold"] = {"kappa": 1.0, "kappa_err": 3.0}
        s["omega_lower"] = dict.fromkeys(HEIGHTS, lo)
        s["linear_share"], s["linear_share_err"] = {"h/2": 0.98}, {"h/2": 0.04}
        return over, studies, s

    base = [member(25.0, a, (o, o + 1, o + 2), ["A"]) for a, o in ((0.025, 1.0), (0.05, 2.0))]
    for lo, counted in ((9.0, True), (2.5, False)):
        c = next(c for c in claims(_fake(base + [bingham(0.1, lo)]), pl)
                 if c.claim.startswith("(iii)"))  # fmt: skip
        assert ("3 of their points are lower bounds" in c.numbers) == counted, c.numbers
        assert "Omega rises with A in 100 % of the 3" in c.numbers
        assert f"at 95 %: A=0.1 {lo:g}" in c.context
        # The share has a value there too; members without one (older summaries) are left out.
        assert ("share of the stress (1: a Bingham layer), against A: theta 25: A=0.1 0.98"
                not in c.context)  # one point: no series
    c = next(c for c in claims(_fake([
        (o, st, {**s, "linear_share": {"h/2": v}, "linear_share_err": {"h/2": 0.05}})
        for (o, st, s), v in zip(base, (0.5, 0.67), strict=True)] + [bingham(0.1, 9.0)]), pl)
        if c.claim.startswith("(iii)"))  # fmt: skip
    assert ("against A: theta 25: A=0.025 0.5+-0.05, A=0.05 0.67+-0.05, A=0.1 0.98+-0.04."
            in c.context), c.context
    # Two bounds have no known order: only the first above the values counts.
    c = next(c for c in claims(_fake(base + [bingham(0.075, 3.0), bingham(0.1, 9.0)]), pl)
             if c.claim.startswith("(iii)"))  # fmt: skip
    assert "3 of their points are lower bounds" in c.numbers, c.numbers


def test_fig6_draws_the_linear_share_where_omega_has_only_a_bound(tmp_path):
    from chuteflow.paper.figures import fig6_omega

    def member(A, om, share, lower=None):
        s = {"regime": "steady", "omega": dict.fromkeys(HEIGHTS, om),
             "omega_err": dict.fromkeys(HEIGHTS, 0.1 * om),
             "linear_share": dict.fromkeys(HEIGHTS, share),
             "linear_share_err": dict.fromkeys(HEIGHTS, 0.05),
             "modified_bagnold": {"kappa": 10.0, "kappa_err": 2.0},
             "bagnold": {"kappa": 30.0}}  # fmt: skip
        if lower is not None:  # kappa zero within its errors: Omega bounded below only
            s["modified_bagnold"] = {"kappa": 1.0, "kappa_err": 3.0}
            s["omega_lower"] = dict.fromkeys(HEIGHTS, lower)
        return {"run.theta": 25.0, "contact.A": A}, ["A"], s

    res = _fake([member(0.025, 1.0, 0.5), member(0.1, 1e9, 0.98, lower=9.0)])
    fig6_omega(res, PLANS["laptop"], tmp_path / "fig6", "test")
    rows = [r for r in read_table(tmp_path / "fig6.csv") if r["height"] == "h/2"]
    def given(r, k):  # a blank cell: not this row's number
        return r[k] is not None and math.isfinite(r[k])

    omega = {r["A"]: r["omega"] for r in rows if given(r, "omega")}
    share = {r["A"]: (r["linear_share"], r["linear_share_err"]) for r in rows
             if given(r, "linear_share")}  # fmt: skip
    assert omega == {0.025: 1.0}
    assert [r["omega_lower"] for r in rows if given(r, "omega_lower")] == [9.0]
    assert share == {0.025: (0.5, 0.05), 0.1: (0.98, 0.05)}
    assert (tmp_path / "fig6.png").exists()


def test_omega_at_its_bound_zero_does_not_make_claim_iv():
    # At A = 0 the modified-Bagnold fit puts Omega at its bound 0 (1e-16, 6e-20): a "fall"
    # between two zeros is no fall. A fall larger than its errors is.
    pl = PLANS["laptop"]

    def kn_member(kn, om, err):
        return ({"contact.A": 0.0, "contact.kn": kn}, ["kn"],
                {"regime": "steady", "omega": {"h/2": om}, "omega_err": {"h/2": err},
                 "modified_bagnold": {"kappa": 24.0, "kappa_err": 1.2},
                 "bagnold": {"kappa": 26.0}})  # fmt: skip

    zeros = [kn_member(5e4, 1.1e-16, 0.031), kn_member(8e5, 6.0e-20, 0.079)]
    c = claims(_fake(zeros), pl)[3]
    assert c.verdict == "not held" and "0 within 2 sigma" in c.numbers
    real = [kn_member(5e4, 0.9, 0.1), kn_member(8e5, 0.2, 0.1)]
    assert claims(_fake(real), pl)[3].verdict == "held"


def test_claims_rest_on_steady_members_only():
    pl = PLANS["laptop"]
    l, th = 0.01, pl.ref_theta

    def a_member(A, regime):
        return ({"contact.A": A, "run.theta": th}, ["A"],
                {"plug_thickness": 0.6 * plug_eq11(A, l, th), "plug_thickness_err": 0.5,
                 "regime": regime})  # fmt: skip

    # The same plugs as a held claim (i), but on flows still accelerating: not judged.
    running = [a_member(a, "unstable") for a in (0.0, 0.03, 0.06, 0.09)]
    c = claims(_fake(running), pl)[0]
    assert c.verdict == "inconclusive" and c.steady_members == "0 of 4"
    assert "grain-steps" in c.numbers and "an estimate" in c.numbers
    mixed = [a_member(0.0, "steady"), a_member(0.03, "steady"), a_member(0.06, "steady"),
             a_member(0.09, "unstable")]  # fmt: skip
    c = claims(_fake(mixed), pl)[0]
    assert c.verdict == "held" and c.steady_members == "3 of 4"


def test_report_counts_the_plugs_denser_than_the_flow():
    pl = PLANS["laptop"]

    def member(A, jump, sig):
        return ({"contact.A": A, "run.theta": pl.ref_theta}, ["A"],
                {"plug_thickness": 3.0, "plug_method": "shear_rate", "regime": "unstable",
                 "plug_density": {"jump": jump, "significance": sig}})  # fmt: skip

    res = _fake([member(0.0, -0.002, -0.7), member(0.05, 0.004, 1.2), member(0.1, 0.03, 6.0)])
    line = claims(res, pl)[0].context
    assert "denser than the layer below at 3 sigma in 1 of 3" in line
    assert "-0.0020 to +0.0300" in line


def test_phase_diagram_rings_the_regimes_the_whole_flow_decided(tmp_path):
    from chuteflow.paper.figures import fig2_phase

    def member(theta, regime, basis, until):
        return ({"run.theta": theta}, ["phase"],
                {"regime": regime, "regime_rule": {"basis": basis}, **until})  # fmt: skip

    at_max = {"until": {"regime": "no_flow", "max_time_reached": True}}
    res = _fake([member(24.0, "steady", "approach", at_max),  # the rule of today re-judged it
                 member(25.0, "steady", "trend", at_max),
                 member(26.0, "unstable", "approach", {}),  # fixed length, judged at its end
                 # stopped by the judge (a runaway): the end-of-run rule did not decide it
                 member(27.0, "unstable", "approach",
                        {"until": {"regime": "unstable", "max_time_reached": False}})])
    fig2_phase(res, tmp_path / "fig2", "test")
    rows = read_table(tmp_path / "fig2.csv")
    assert [r["by_whole_flow"] for r in rows] == ["True", "False", "True", "False"]
    assert (tmp_path / "fig2.png").exists()


def test_a_mean_over_seeds_is_no_surer_than_its_members():
    from chuteflow.paper.members import mean_over_seeds

    # Two seeds that agree by chance: the members' own errors bound the mean's.
    m, e, n = mean_over_seeds([5.02, 4.88], [2.08, 2.23])
    assert (m, n) == (pytest.approx(4.95), 2) and e == pytest.approx(2.155 / math.sqrt(2))
    # Seeds that scatter more than their errors: the spread between them.
    assert mean_over_seeds([1.0, 3.0], [0.1, 0.1])[1] == pytest.approx(1.0)
    # No own errors (a fraction counted): the spread alone; one member: its own error.
    assert mean_over_seeds([0.75, 0.745], [None, None])[1] == pytest.approx(0.0025)
    assert mean_over_seeds([2.0, None], [0.3, None]) == (2.0, 0.3, 1)


def test_paper_smoke_scale_end_to_end(tmp_path, capsys):
    out = tmp_path / "paper"
    assert cli.main(["paper", "--scale", "smoke", "-o", str(out), "--quiet"]) == 0
    rows = read_table(out / "sweep.csv")
    assert len(rows) == len(PLANS["smoke"].sweep().members)
    assert all(r["status"] == "done" for r in rows)
    figs = sorted(p.name for p in (out / "figures").glob("fig*.png"))
    assert [f[:4] for f in figs] == ["fig2", "fig3", "fig4", "fig5", "fig6", "fig7", "fig8"]
    assert all((out / "figures" / f).with_suffix(".csv").exists() for f in figs)
    cl = json.loads((out / "claims.json").read_text())
    assert len(cl) == 6
    # Claim (v) reads the contacts' survival, with errors; Fig. 8 draws it (data beside).
    assert "Kaplan-Meier" in cl[4]["numbers"], cl[4]
    assert (out / "figures" / "fig8_contact_lifetimes_survival.csv").exists()
    assert all(c["verdict"] in ("held", "not held", "partly held", "inconclusive") for c in cl)
    report = (out / "report.md").read_text()
    assert "scale `smoke`" in report and all(f"figures/{f}" in report for f in figs)
    assert "## Beyond the paper: the local rheology" in report
    # Again: every member is skipped, the report is rebuilt.
    stamp = (out / "members" / rows[0]["member"] / "member.json").read_text()
    assert cli.main(["paper", "--scale", "smoke", "-o", str(out), "--quiet"]) == 0
    assert (out / "members" / rows[0]["member"] / "member.json").read_text() == stamp
    assert math.isfinite(rows[0]["n_grains"])
    # After a change to the analysis: every member analysed again, and sweep.csv with it.
    (out / "sweep.csv").unlink()
    assert cli.main(["paper", "--scale", "smoke", "-o", str(out), "--report-only",
                     "--reanalyze", "--quiet"]) == 0
    assert [r["member"] for r in read_table(out / "sweep.csv")] == [r["member"] for r in rows]


def test_a_ramp_in_A_continues_each_member_from_the_one_before(tmp_path):
    common = "".join(f'"{k}" = {json.dumps(v)}\n' for k, v in TINY.items())
    text = ('base = "quick"\n[set]\n' + common + '"contact.A" = 0.0\n'
            '[[member]]\nname = "A0"\n'
            '[[member]]\nname = "A0.05"\nstart_from = "A0"\nset = {"contact.A" = 0.05}\n'
            '[[member]]\nname = "A0.1"\nstart_from = "A0.05"\nset = {"contact.A" = 0.1}\n'
            '[[member]]\nname = "wide"\nstart_from = "A0.1"\nset = {"contact.A" = 0.1, '
            '"run.replicate" = [2, 1], "geometry.Lx" = 10.0, "run.steps" = 300}\n')
    sw = load_sweep(_write(tmp_path / "ramp.toml", text))
    assert [m.start_from for m in sw.members] == [None, "A0", "A0.05", "A0.1"]
    back = load_sweep(_write(tmp_path / "back.toml", sw.to_toml()))
    assert [m.start_from for m in back.members] == [None, "A0", "A0.05", "A0.1"]
    # Two Dask workers: each continuation must still wait for the member it continues.
    run_sweep_(sw, tmp_path / "out", workers=2, threads=1, progress=False)
    rows = {r["member"]: r for r in read_table(tmp_path / "out" / "sweep.csv")}
    assert all(r["status"] == "done" for r in rows.values())
    assert rows["A0.1"]["start_from"] == "A0.05" and rows["A0"]["start_from"] is None
    m = tmp_path / "out" / "members"
    from chuteflow.engine import Simulation

    parent, _ = Simulation.load(m / "A0.05" / "final.npz")
    child, extra = Simulation.load(m / "A0.1" / "final.npz")
    assert int(extra["flow_start"]) == parent.step and child.contact.A == 0.1
    s = json.loads((m / "A0.1" / "analysis" / "summary.json").read_text())
    assert s["start_from"]["start_from"] == str((m / "A0.05").resolve())
    assert (tmp_path / "out" / "ke_panels.png").exists()
    # A member may tile its parent: the geometry must be the parent's tiled.
    wide = json.loads((m / "wide" / "setup.json").read_text())
    assert wide["replicate"] == [2, 1] and wide["start_from"] == str((m / "A0.1").resolve())
    tile = '"run.replicate" = [2, 1], "geometry.Lx" = 10.0'
    for wrong, match in (('"run.replicate" = [2, 1], "geometry.Lx" = 5.0', "tiled 2 x 1"),
                         ('"geometry.Lx" = 10.0', "differs from this run's")):
        with pytest.raises(ConfigError, match=match):
            load_sweep(_write(tmp_path / "w.toml", text.replace(tile, wrong)))
    orphan = text.replace('name = "wide"\nstart_from = "A0.1"\n', 'name = "wide"\n')
    with pytest.raises(ConfigError, match="give the member a start_from"):
        load_sweep(_write(tmp_path / "o.toml", orphan))
    # A chain must name members of the sweep, without loops.
    bad = text.replace('start_from = "A0"', 'start_from = "nobody"')
    with pytest.raises(ConfigError, match="nobody"):
        load_sweep(_write(tmp_path / "bad.toml", bad))
    loop = text.replace('name = "A0"\n', 'name = "A0"\nstart_from = "A0.1"\n', 1)
    with pytest.raises(ConfigError, match="loops"):
        load_sweep(_write(tmp_path / "loop.toml", loop))


def test_a_figures_steadiness_note_counts_states_gaps_and_wander():
    from chuteflow.paper.members import approach_wander, steadiness_note

    def m(A, regime, approach):
        return ({"contact.A": A}, ["A"], {"regime": regime, "approach": approach})

    rs = _fake([m(0.0, "steady", {"state": "levelled", "gap": 0.012, "wander": 0.004,
                                  "wander_stretches": 5}),
                m(0.05, "steady", {"state": "approaching", "gap": -0.031, "wander": float("nan"),
                                   "wander_stretches": 2}),
                m(0.1, "no_flow", None)])  # fmt: skip
    note = steadiness_note(rs)
    assert note.startswith("how steady (2 flowing): 1 approaching, 1 levelled")
    assert "window KE -3.1 to +1.2 % below" in note and "wander 0.4-0.4 %" in note
    assert approach_wander(rs[0]) == "0.4 (5)" and approach_wander(rs[1]) == ""
    assert steadiness_note(rs[2:]) == "no flowing members"
