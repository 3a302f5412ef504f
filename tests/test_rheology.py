"""The local rheology across runs (chuteflow.rheology) on synthetic runs of a known law."""

import json
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from chuteflow.cli import main
from chuteflow.constants import RHO_S
from chuteflow.files import write_csv
from chuteflow.rheology import LocalRheology, RunPoints, load_run, plug_from_stress

#: mu = 0.38 + 0.9 I + 0.035 Coh + 0.3 I Coh; phi = 0.6 - 0.2 I - 0.01 Coh.
LAW = (0.38, 0.9, 0.035, 0.3)
PHI = 0.59
H = 24.0
F_PER_A = 85.78  # the peak cohesive force per unit A [m g]


def _law_I(theta: float, coh: np.ndarray) -> np.ndarray:
    mu_s, a, b, c = LAW
    with np.errstate(invalid="ignore"):  # Coh = inf above the surface: NaN, no flow
        return (math.tan(math.radians(theta)) - mu_s - b * coh) / (a + c * coh)


def _exact_plug(theta: float, A: float) -> float:
    if A == 0:
        return 0.0
    mu_s, _, b, _ = LAW
    coh_stop = (math.tan(math.radians(theta)) - mu_s) / b
    szz_stop = F_PER_A * A / coh_stop
    return szz_stop / (RHO_S * PHI * math.cos(math.radians(theta)))


def _run(theta: float, A: float, noise: float = 0.01, scale: float = 1.0, seed: int = 0,
         regime: str = "steady", denser: float = 0.0,
         base_looser: float = 0.0) -> RunPoints:  # fmt: skip
    rng = np.random.default_rng(seed)
    zp = np.arange(0.0, H + 0.5, 0.5)
    szz = RHO_S * PHI * math.cos(math.radians(theta)) * np.clip(H - zp, 0, None)
    bond = F_PER_A * A
    z = np.arange(2.0, H - 1.0, 1.0)
    s = RHO_S * PHI * math.cos(math.radians(theta)) * (H - z)
    coh = bond / s
    inertial = _law_I(theta, coh) * scale
    ok = inertial > 0.005
    z, s, coh, inertial = z[ok], s[ok], coh[ok], inertial[ok]
    inertial = inertial * (1 + noise * rng.standard_normal(inertial.size))
    mu = np.full(z.size, math.tan(math.radians(theta)))
    phi = 0.6 - 0.2 * inertial - 0.01 * coh + denser - base_looser * (z < 3.5)
    # The exact law's velocity: its shear rate integrated up from a slip of 0.3 at the base.
    with np.errstate(divide="ignore"):
        coh_p = np.where(szz > 0, bond / np.where(szz > 0, szz, 1.0), np.inf)
    rate = np.clip(np.nan_to_num(_law_I(theta, coh_p), nan=0.0), 0, None) * np.sqrt(
        szz / RHO_S) * scale
    vx = 0.3 + np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(zp))])
    return RunPoints(name=f"th{theta:g}_A{A:g}", theta=theta, A=A, bond_number=bond,
                     regime=regime, steadiness=f"regime {regime}", surface_height=H,
                     plug_thickness=_exact_plug(theta, A), plug_thickness_err=0.5,
                     plug_thickness_eq11=0.0, z=z, inertial=inertial, mu=mu, phi=phi, szz=s,
                     profile_z=zp, profile_szz=szz, profile_vx=vx,
                     profile_vx_err=np.full(zp.size, 0.01))  # fmt: skip


def _runs(**kw: float) -> list[RunPoints]:
    return [_run(t, A, seed=k, **kw) for k, (t, A) in enumerate(
        (t, A) for t in (23.0, 25.0, 27.0) for A in (0.0, 0.05, 0.1))]  # fmt: skip


def test_the_stress_gives_the_plug_where_sigma_zz_reaches_the_stop():
    z = np.arange(0.0, 20.5, 1.0)
    szz = 2.0 * (20.0 - z)
    assert plug_from_stress(z, szz, 20.0, 7.0) == pytest.approx(3.5)
    assert plug_from_stress(z, szz, 20.0, 0.0) == 0.0
    assert plug_from_stress(z, szz, 20.0, math.inf) == 20.0  # no flow anywhere
    assert plug_from_stress(z, szz, 20.0, 100.0) == 20.0


def test_the_law_is_recovered_from_runs_at_three_angles():
    lr = LocalRheology().compute(_runs())
    assert lr.undetermined_without == []
    got = [lr.friction[t] for t in ("1", "I", "coh", "I*coh")]
    for g, want in zip(got, LAW, strict=True):
        assert abs(g.value - want) < max(4 * g.err, 0.02 * abs(want)), (g, want)
        assert g.err < 0.5 * abs(want)
    d = lr.dilatancy
    assert d["1"].value == pytest.approx(0.6, abs=3e-3)
    assert d["coh"].value == pytest.approx(-0.01, abs=3e-3)
    for q in lr.per_run:
        assert abs(q["I_offset"]) < 0.01, q
        assert abs(q["phi_offset"]) < 1e-4 and abs(q["phi_offset_left_out"]) < 1e-4, q
        # The law's velocity, from the measured one at the lowest state point, is the exact's.
        assert abs(q["velocity_offset"]) < 0.01 and q["velocity_offset_err"] < 0.03, q
        assert q["surface_velocity_law"] == pytest.approx(q["surface_velocity"], rel=0.01)
        if q["A"] > 0:
            w = _exact_plug(q["theta"], q["A"])
            assert q["plug_thickness_yield"] == pytest.approx(w, rel=0.05), q
            assert q["plug_thickness_yield_left_out"] == pytest.approx(w, rel=0.1), q
            assert 0 < q["plug_thickness_yield_err"] < 0.2 * w
            # The measurement's rule finds the shear stopped a little below the yield line.
            assert w < q["plug_thickness_rheology"] < w + 3.0, q
            assert 0 < q["plug_thickness_rheology_err"] < 0.2 * q["plug_thickness_rheology"]
        else:
            assert q["plug_thickness_yield"] == 0.0
            # gdot ~ sqrt(depth) is a tenth at 1 % depth: the rule sees no plug below its top bin
            assert q["plug_thickness_rheology"] <= 1.0 + 1e-9
    assert lr.coh_stop(25.0) == pytest.approx((math.tan(math.radians(25)) - 0.38) / 0.035,
                                              rel=0.05)  # fmt: skip


def test_a_run_off_the_local_law_shows_its_offset():
    runs = _runs()
    runs[4] = _run(25.0, 0.05, scale=1.25, seed=4)  # a run that flows faster than the law
    lr = LocalRheology().compute(runs)
    off = {q["run"]: q["I_offset"] for q in lr.per_run}
    assert off["th25_A0.05"] > 0.1
    others = [abs(v) for k, v in off.items() if k != "th25_A0.05"]
    assert max(others) < off["th25_A0.05"] / 2


def test_held_out_runs_are_predicted_not_fitted():
    runs = _runs()
    on_law = _run(26.0, 0.07, seed=20)  # another angle and cohesion on the same law
    faster = _run(26.0, 0.03, scale=1.25, seed=21)  # and one that flows 25 % faster
    creeping = _run(26.0, 0.02, scale=0.3, seed=22, regime="no_flow")  # predicted, not tested
    lr = LocalRheology().compute(runs, held_out=[on_law, faster, creeping])
    alone = LocalRheology().compute(runs)
    for t in lr.friction:  # the held-out runs do not enter the fit or its errors
        assert lr.friction[t] == alone.friction[t]
    assert lr.per_run == alone.per_run
    got = {q["run"]: q for q in lr.held_out}
    q = got["th26_A0.07"]
    assert not q["fitted"] and abs(q["I_offset"]) < 0.02 and abs(q["velocity_offset"]) < 0.02
    assert q["plug_thickness_yield"] == pytest.approx(_exact_plug(26.0, 0.07), rel=0.05)
    assert q["plug_thickness_left_out"] == q["plug_thickness_rheology"]
    assert 0 < q["I_offset_err"] < 0.02 and 0 < q["surface_velocity_law_err"]
    q = got["th26_A0.03"]
    assert q["I_offset"] == pytest.approx(0.25, abs=0.03)
    assert q["velocity_offset"] == pytest.approx(0.25, abs=0.03)
    q = got["th26_A0.02"]
    assert not q["steady"] and q["velocity_offset"] == pytest.approx(-0.7, abs=0.05)
    t = lr.held_out_test
    assert t["I_offset"]["n"] == 2 and t["I_offset"]["chi2_per_dof"] > 10
    assert t["I_offset"]["fitted_rms"] < 0.01
    z, u = lr.velocity["th26_A0.07"]
    inside = np.isfinite(u)
    assert np.allclose(u[inside], on_law.profile_vx[inside], rtol=0.02, atol=0.02)
    assert not np.isfinite(u[z < on_law.z.min() - 0.25]).any()  # not below the law's bins
    assert LocalRheology().compute(runs, held_out=[on_law]).held_out_test[
        "velocity_offset"]["chi2_per_dof"] < 4


def test_the_law_needs_angles_runs_and_cohesion_to_determine_it():
    one_angle = [_run(25.0, A) for A in (0.0, 0.05, 0.1)]
    with pytest.raises(ValueError, match="two or more angles"):
        LocalRheology().compute(one_angle)
    with pytest.raises(ValueError, match="at least 3"):
        LocalRheology().compute(_runs()[:2])
    dry = [_run(t, 0.0) for t in (23.0, 25.0, 27.0)]
    with pytest.raises(ValueError, match="cohesive run"):
        LocalRheology().compute(dry)
    fit = LocalRheology(("I",)).compute(dry)  # mu(I) alone from dry runs
    assert fit.friction["1"].value == pytest.approx(0.38, abs=0.01)
    assert fit.friction["I"].value == pytest.approx(0.9, rel=0.05)
    with pytest.raises(ValueError, match="unknown"):
        LocalRheology(("I", "coh^3")).compute(_runs())


def _write_run(d, r: RunPoints) -> None:
    a = d / "analysis"
    a.mkdir(parents=True)
    s = {"theta": r.theta, "A": r.A, "bond_number": r.bond_number, "regime": r.regime,
         "surface_height": r.surface_height, "plug_thickness": r.plug_thickness,
         "plug_thickness_err": r.plug_thickness_err, "plug_thickness_eq11": 1.0,
         "approach": {"state": "levelled", "gap": 0.01, "gap_err": 0.02},
         "until": {"reason": "max_time reached"}}  # fmt: skip
    (a / "summary.json").write_text(json.dumps(s))
    write_csv(a / "rheology.csv", {"z": r.z, "I": r.inertial, "mu": r.mu, "phi": r.phi,
                                   "szz": r.szz})  # fmt: skip
    write_csv(a / "profile_mean.csv", {"z": r.profile_z, "szz": r.profile_szz,
                                       "vx": r.profile_vx, "vx_err": r.profile_vx_err})


def test_the_command_writes_the_law_and_leaves_out_unsteady_runs(tmp_path, capsys):
    runs = _runs()
    runs.append(_run(30.0, 0.1, regime="unstable"))
    dirs = []
    for r in runs:
        _write_run(tmp_path / r.name, r)
        dirs.append(str(tmp_path / r.name))
    assert load_run(dirs[0]).steadiness == "regime steady, approach levelled (gap +1.0 +- 2.0 %)"
    out = tmp_path / "out"
    assert main(["rheology", *dirs, "-o", str(out)]) == 0
    printed = capsys.readouterr()
    assert "th30_A0.1 left out (regime unstable: max_time reached" in printed.err
    js = json.loads((out / "local_rheology.json").read_text())
    assert js["friction"]["terms"] == ["1", "I", "coh", "I*coh"]
    assert js["friction"]["coh"] == pytest.approx(0.035, rel=0.1)
    assert len(js["runs"]) == 9 and js["runs"][0]["steadiness"].startswith("regime steady")
    for f in ("state_points.csv", "plugs.csv", "local_rheology.png", "velocity_profiles.csv",
              "velocity_from_law.png"):
        assert (out / f).stat().st_size > 0
    held = tmp_path / "th26_A0.07"
    _write_run(held, _run(26.0, 0.07, seed=20))
    assert main(["rheology", *dirs, "--held-out", str(held), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "th26_A0.07 (held out): theta 26" in printed
    assert re.search(r"held out, velocity_offset: weighted mean [-+]\d", printed)
    js = json.loads((out / "local_rheology.json").read_text())
    assert len(js["runs"]) == 9 and js["held_out"][0]["run"] == "th26_A0.07"
    assert "velocity_offset" in js["held_out_test"]
    assert (out / "plugs.csv").read_text().count("\n") == 11  # header, 9 fitted, 1 held out
    assert main(["rheology", *dirs, "--held-out", dirs[1], "-o", str(out)]) == 2
    assert "given twice" in capsys.readouterr().err
    assert main(["rheology", *dirs[:3], "-o", str(out)]) == 2  # one angle only
    assert "two or more angles" in capsys.readouterr().err
    assert main(["rheology", *dirs, "-o", str(out), "--terms", "I,I"]) == 2
    assert "distinct terms" in capsys.readouterr().err
    assert main(["rheology", str(tmp_path / "nowhere"), *dirs[:3], "-o", str(out)]) == 2
    assert "no summary.json" in capsys.readouterr().err
    assert main(["rheology", *dirs, "-o", str(out), "--base-layer", "-1"]) == 2
    assert "rheology: base_layer = -1.0: allowed: a height >= 0" in capsys.readouterr().err
    assert main(["rheology", *dirs, "-o", str(out), "--base-layer", "3.5"]) == 0
    printed = capsys.readouterr().out
    assert "(state points under 3.5 d above the base left out)" in printed
    assert re.search(r"^2 d above the base \(9 runs\): phi [-+]0\.\d{4} \+- ", printed, re.M)
    assert json.loads((out / "local_rheology.json").read_text())["base_layer"] == 3.5



def test_a_study_stores_its_inputs_and_is_fitted_again_from_them_alone(tmp_path, capsys):
    import shutil

    runs = [*_runs(), _run(30.0, 0.1, regime="unstable")]
    dirs = []
    for r in runs:
        _write_run(tmp_path / "runs" / r.name, r)
        dirs.append(str(tmp_path / "runs" / r.name))
    (tmp_path / "runs" / runs[0].name / "analysis" / "dumps.bin").write_bytes(b"0" * 10_000)
    held = tmp_path / "runs" / "th26_A0.07"
    _write_run(held, _run(26.0, 0.07, seed=20))
    out, again = tmp_path / "out", tmp_path / "again"
    assert main(["rheology", *dirs, "--held-out", str(held), "-o", str(out),
                 "--base-layer", "2.5"]) == 0  # fmt: skip
    first = capsys.readouterr()
    inputs = out / "inputs"
    names = json.loads((inputs / "runs.json").read_text())
    assert names == {"fitted": [r.name for r in runs], "held_out": ["th26_A0.07"]}
    assert sorted(p.name for p in (inputs / runs[0].name).iterdir()) == [
        "profile_mean.csv", "rheology.csv", "summary.json"]  # not the rest of the analysis
    shutil.rmtree(tmp_path / "runs")  # the study alone
    for src in (out, inputs):
        assert main(["rheology", "--inputs", str(src), "-o", str(again),
                     "--base-layer", "2.5"]) == 0  # fmt: skip
        second = capsys.readouterr()
        assert second.out == first.out.replace(str(out), str(again))
        assert "th30_A0.1 left out (regime unstable" in second.err  # judged as then
        for f in ("local_rheology.json", "state_points.csv", "plugs.csv"):
            assert (again / f).read_bytes() == (out / f).read_bytes()
    assert (again / "inputs" / "runs.json").read_text() == (inputs / "runs.json").read_text()
    # a new bed tested against the stored study: held out beside its own
    new = tmp_path / "new" / "th24_A0.03"
    _write_run(new, _run(24.0, 0.03, seed=40, denser=0.01))
    assert main(["rheology", "--inputs", str(out), "--held-out", str(new), "-o",
                 str(again)]) == 0  # fmt: skip
    assert "th24_A0.03 (held out)" in capsys.readouterr().out
    js = json.loads((again / "local_rheology.json").read_text())
    assert [q["run"] for q in js["held_out"]] == ["th26_A0.07", "th24_A0.03"]
    assert js["held_out"][1]["phi_offset"] == pytest.approx(0.01, abs=1e-3)
    assert json.loads((again / "inputs" / "runs.json").read_text())["held_out"] == [
        "th26_A0.07", "th24_A0.03"]
    assert main(["rheology", "-o", str(again)]) == 2
    assert "give run directories or --inputs" in capsys.readouterr().err
    assert main(["rheology", "--inputs", str(tmp_path), "-o", str(again)]) == 2
    assert "no runs.json" in capsys.readouterr().err

def test_the_paper_report_fits_the_law_over_its_steady_members_of_one_material(tmp_path):
    from types import SimpleNamespace

    from chuteflow.paper.report import _local_rheology

    res = []
    for k, r in enumerate([*_runs(), _run(25.0, 0.1, scale=2.0, seed=9)]):
        r.name = f"m{k}"
        _write_run(tmp_path / r.name, r)
        res.append(SimpleNamespace(status="done", steady=True, dir=tmp_path / r.name,
                                   kn=2e5 if k < 9 else 5e4))  # the last: another material
    res.append(SimpleNamespace(status="failed", steady=False, dir=tmp_path / "x", kn=2e5))
    fig, text = _local_rheology(res, tmp_path / "figs")
    assert fig == "local_rheology/local_rheology.png" and (tmp_path / "figs" / fig).exists()
    assert "Over the 9 steady members with kn = 200000" in text
    assert len(re.findall(r"\n\| m\d", text)) == 9 and "| m9 |" not in text
    assert "phi = (0.6" in text and re.search(r"by the base \(2 d, [-+]0\.0000 \+- ", text)
    assert all(re.search(r"\| [-+]0\.000\d \+- 0\.\d{4} \|$", row)
               for row in text.splitlines() if re.match(r"\| m\d", row))
    fig, text = _local_rheology(res[:3], tmp_path / "figs2")
    assert fig is None and text.startswith("Not fitted: runs: all at theta = 23 deg")


def test_a_jackknife_that_would_leave_one_angle_has_no_error():
    runs = [_run(25.0, A, seed=k) for k, A in enumerate((0.0, 0.05, 0.1))] + [_run(27.0, 0.1)]
    lr = LocalRheology().compute(runs)
    assert lr.friction["coh"].value == pytest.approx(0.035, rel=0.1)
    assert math.isnan(lr.friction["coh"].err)  # without the 27 deg run the law is undetermined
    assert lr.undetermined_without == ["th27_A0.1"]
    q = lr.per_run[-1]
    assert math.isnan(q["plug_thickness_left_out"]) and math.isnan(q["I_offset_err"])


def test_the_reports_script_is_valid_and_fits_the_runs_it_makes():
    script = Path(__file__).parents[1] / "reports" / "rheology" / "make.sh"
    subprocess.run(["bash", "-n", str(script)], check=True)
    text = script.read_text()
    made = set(re.findall(r"^go (\S+)", text, re.M))
    fitted = re.search(r"members=\(([^)]*)\)", text).group(1).split()
    held = re.search(r"held=\(([^)]*)\)", text).group(1).split()
    assert fitted and held and set(fitted + held) <= made and not set(fitted) & set(held)


def test_the_regime_study_makes_every_run_it_tables_as_the_rheology_study_does():
    reports = Path(__file__).parents[1] / "reports"
    script = reports / "regime" / "make.sh"
    subprocess.run(["bash", "-n", str(script)], check=True)
    text = script.read_text()
    lines = dict(re.findall(r"^go (\S+)(.*)$", text, re.M))
    names = re.search(r"names=\(([^)]*)\)", text).group(1).split()
    assert names and set(names) <= set(lines)
    # The runs both studies make are made by the same lines, so either script's runs serve.
    rheology = dict(re.findall(r"^go (\S+)(.*)$", (reports / "rheology" / "make.sh").read_text(),
                               re.M))  # fmt: skip
    shared = set(lines) & set(rheology)
    assert {"h16-th27-A0.1", "th26-A0.15", "th23-A0"} <= shared
    assert all(lines[n] == rheology[n] for n in shared), [n for n in shared
                                                          if lines[n] != rheology[n]]


def test_the_offsets_trend_with_theta_is_a_weighted_line():
    from chuteflow.rheology import _offset_trend

    rows = [{"theta": t, "I_offset": 0.02 * (t - 25.0), "I_offset_err": 0.01}
            for t in (23.0, 24.0, 25.0, 26.0, 27.0)]  # fmt: skip
    tr = _offset_trend(rows)
    assert tr["per_degree"].value == pytest.approx(0.02)
    assert tr["per_degree"].err == pytest.approx(0.01 / math.sqrt(10))
    assert tr["chi2_per_dof"] == pytest.approx(0.0, abs=1e-12)
    assert tr["chi2_per_dof_no_offset"] == pytest.approx((4 + 1 + 0 + 1 + 4) * 4 / 5)
    assert _offset_trend(rows[:2]) == {}  # too few runs
    assert _offset_trend([{**r, "theta": 25.0} for r in rows]) == {}  # one angle
    lr = LocalRheology().compute(_runs())
    assert abs(lr.offset_trend["per_degree"].value) < 3 * lr.offset_trend["per_degree"].err


def test_a_held_out_run_packed_denser_than_the_law_shows_its_phi_offset():
    runs = _runs()
    on_law = _run(26.0, 0.07, seed=20)
    denser = _run(26.0, 0.03, seed=21, denser=0.01)  # the same flow, packed 0.01 denser
    lr = LocalRheology().compute(runs, held_out=[on_law, denser])
    got = {q["run"]: q for q in lr.held_out}
    assert abs(got["th26_A0.07"]["phi_offset"]) < 1e-4
    assert got["th26_A0.03"]["phi_offset"] == pytest.approx(0.01, abs=5e-4)
    assert abs(got["th26_A0.03"]["I_offset"]) < 0.02  # its flow is on the friction law
    assert 0 < got["th26_A0.03"]["phi_offset_err"] < 1e-3
    t = lr.held_out_test["phi_offset"]
    assert t["n"] == 2 and t["mean"].value > 0.002 and t["fitted_rms"] < 1e-4


def test_a_base_layer_packed_looser_shows_by_height_and_can_be_left_out():
    runs = [_run(t, A, seed=k, base_looser=0.01) for k, (t, A) in enumerate(
        (t, A) for t in (23.0, 25.0, 27.0) for A in (0.0, 0.05, 0.1))]  # fmt: skip
    whole = LocalRheology().compute(runs)
    bh = whole.by_height
    assert bh["z"][:3] == [2.0, 3.0, 4.0] and bh["runs"][0] == len(runs)
    # the fit spreads the layer's deficit over every point; the layer stands out by 0.01
    step = bh["phi_offset"][2] - bh["phi_offset"][0]
    assert step == pytest.approx(0.01, abs=5e-4) and bh["phi_offset_err"][0] < 5e-4
    assert bh["phi_offset"][1] == pytest.approx(bh["phi_offset"][0], abs=5e-4)
    assert whole.dilatancy["1"].value < 0.6 - 5e-4  # biased by the layer
    cut = LocalRheology(base_layer=3.5).compute(runs)
    assert cut.dilatancy["1"].value == pytest.approx(0.6, abs=1e-4)
    assert all(abs(q["phi_offset"]) < 1e-4 for q in cut.per_run)
    # by_height still shows the layer left out, now against the unbiased law
    assert cut.by_height["phi_offset"][0] == pytest.approx(-0.01, abs=2e-4)
    z, in_law = np.array(cut.points["z"]), np.array(cut.points["in_law"])
    assert z.size == sum(r.z.size for r in runs) and np.array_equal(in_law, z >= 3.5)
    zp, u = cut.velocity[runs[0].name]
    assert zp[np.isfinite(u)].min() >= 3.5  # the law's velocity starts above the layer


@pytest.mark.parametrize("bad", [-1.0, math.nan, 30.0])
def test_a_base_layer_out_of_range_is_refused(bad):
    with pytest.raises(ValueError, match="base_layer"):
        LocalRheology(base_layer=bad).compute(_runs())


def test_residuals_by_height_groups_named_runs_also_from_a_stored_state_points_csv(tmp_path):
    import runpy

    import pandas as pd

    from chuteflow.rheology import residuals_by_height, write_local_rheology

    runs = _runs()
    loose = [_run(t, 0.07, seed=30 + k, base_looser=0.01) for k, t in enumerate((24.0, 26.0))]
    lr = LocalRheology().compute(runs, held_out=loose)
    names = [r.name for r in loose]
    assert lr.by_height == residuals_by_height(lr.points)  # default: the fitted runs
    assert max(abs(v) for v in lr.by_height["phi_offset"]) < 1e-3  # they have no layer
    held = residuals_by_height(lr.points, names)
    assert held["z"][0] == 2.0 and held["runs"][0] == 2
    assert held["phi_offset"][0] == pytest.approx(-0.01, abs=5e-4)
    assert held["phi_offset"][2] == pytest.approx(0.0, abs=5e-4)
    assert residuals_by_height(lr.points, names[:1])["z"] == []  # one run: no scatter
    # read back from the stored study, as reports/rheology/by_height.py does
    write_local_rheology(lr, runs + loose, tmp_path)
    stored = pd.read_csv(tmp_path / "state_points.csv").to_dict("list")
    again = residuals_by_height(stored, names)
    assert again["z"] == held["z"]
    assert np.allclose(again["phi_offset"], held["phi_offset"], atol=1e-7)
    script = Path(__file__).parents[1] / "reports" / "rheology" / "by_height.py"
    main_ = runpy.run_path(str(script))["main"]
    main_([str(tmp_path / "state_points.csv"), str(tmp_path / "bh"),
           "--group", f"loose, A = 0.07={','.join(names)}"])  # fmt: skip
    text = (tmp_path / "bh" / "by_height.txt").read_text()
    band = re.search(r"loose, A = 0.07 \(2 runs.*\n  1.5-3.5 d above the base \(2 runs, 4 bins\):"
                     r" phi ([-+.0-9]+)", text)
    assert band and float(band.group(1)) == pytest.approx(-0.01, abs=5e-4)
    assert (tmp_path / "bh" / "by_height.png").stat().st_size > 0
    assert re.search(r"^  th24_A0.07 \(held out\): [-+]0\.\d{4}, I 0\.\d+, Coh ", text, re.M)
    assert "correlation" not in text  # an exact law: nothing to follow
    main_([str(tmp_path / "state_points.csv"), str(tmp_path / "bh"), "--run-band", "1.5,3.5"])
    text = (tmp_path / "bh" / "by_height.txt").read_text()
    assert re.search(r"^  th24_A0.07 \(held out\): -0\.0100, I", text, re.M)
    assert re.search(r"correlation of phi - phi_law with Coh [-+]0\.\d\d, with I", text)
    # a new run against the stored laws, as if held out of the fit
    from chuteflow.rheology import points_against

    study = json.loads((tmp_path / "local_rheology.json").read_text())
    against = points_against([loose[1]], study)
    rows = np.array(lr.points["run"]) == loose[1].name
    for key in ("z", "I", "coh", "phi", "phi_fit", "mu_fit", "I_law", "in_law", "fitted"):
        assert np.allclose(against[key], np.array(lr.points[key])[rows], rtol=1e-12), key
    _write_run(tmp_path / "new" / "th25_A0.09", _run(25.0, 0.09, seed=50, base_looser=0.02))
    main_([str(tmp_path / "state_points.csv"), str(tmp_path / "bh"), "--run-band", "1.5,3.5",
           "--run", str(tmp_path / "new" / "th25_A0.09"), "--group",
           "new=th25_A0.09,th24_A0.07"])  # fmt: skip
    text = (tmp_path / "bh" / "by_height.txt").read_text()
    assert re.search(r"^  th25_A0.09 \(held out\): -0\.0200, I", text, re.M)
    assert re.search(r"^new \(2 runs.*\n  1.5-3.5 d above the base \(2 runs, 4 bins\): "
                     r"phi -0\.0150 ", text, re.M)
    with pytest.raises(SystemExit):
        main_([str(tmp_path / "state_points.csv"), str(tmp_path / "bh"), "--group", "x=nope"])


def _realisations(theta, A, n, state, spread, offset=0.0, rng=None):
    # n realisations of one bed: each packs denser by a frozen draw of the bed's scatter.
    from dataclasses import replace

    out = []
    for k in range(n):
        r = _run(theta, A, seed=100 + k, denser=offset + spread * rng.standard_normal())
        out.append(replace(r, name=f"{r.name}_s{k}", state=state))
    return out


def test_replicates_give_a_held_out_beds_own_error_to_the_test():
    rng = np.random.default_rng(5)
    runs = _runs()
    held = [*_realisations(26.0, 0.07, 4, "a", 0.003, rng=rng),
            *_realisations(24.0, 0.03, 4, "b", 0.003, rng=rng),
            *_realisations(26.0, 0.03, 4, "c", 0.003, rng=rng)]
    lr = LocalRheology().compute(runs, held_out=held)
    sc = lr.bed_scatter["phi_offset"]
    assert (sc["dof"], sc["groups"]) == (9, 3) and 0.0018 < sc["sd"] < 0.0045
    assert [q["state_group"] for q in lr.held_out[:5]] == ["th26_A0.07_s0"] * 4 + [
        "th24_A0.03_s0"]
    assert lr.per_run[0]["state_group"] == lr.per_run[0]["run"]  # no state point: its own
    t = lr.held_out_test["phi_offset"]
    assert t["chi2_per_dof"] > 100  # the law's error alone: a bed's scatter looks like a miss
    b = t["with_bed_scatter"]
    assert b["n_state_points"] == 3 and b["chi2_per_dof"] < 3 and b["p"] > 0.01
    # the law's errors are tiny here: the mean's is the scatter over 12 realisations
    assert b["bed_scatter"] == sc["sd"]
    assert b["mean"].err == pytest.approx(sc["sd"] / math.sqrt(12), rel=0.05)
    # a bed that packs 0.01 denser than the law in every realisation is still a miss
    off = _realisations(24.0, 0.05, 3, "d", 0.003, offset=0.01, rng=rng)
    b = LocalRheology().compute(runs, held_out=held + off).held_out_test["phi_offset"][
        "with_bed_scatter"]
    assert b["n_state_points"] == 4 and b["chi2_per_dof"] > 5 and b["p"] < 1e-3
    # without replicates the test is the law's alone
    alone = LocalRheology().compute(runs, held_out=[held[0], held[4], held[8]])
    assert alone.bed_scatter == {}
    assert "with_bed_scatter" not in alone.held_out_test["phi_offset"]


def test_a_runs_state_point_comes_from_its_config_and_is_stored_with_its_inputs(tmp_path,
                                                                              capsys):
    from chuteflow.config import preset
    from chuteflow.rheology import store_inputs

    dirs = []
    for name, theta, seed, denser in (("a", 25.0, 0, 0.002), ("b", 25.0, 1, -0.002),
                                      ("c", 26.0, 0, 0.0)):
        d = tmp_path / name
        _write_run(d, _run(theta, 0.05, denser=denser))
        cfg = preset("quick")
        cfg = cfg.model_copy(update={"run": cfg.run.model_copy(update={"theta": theta,
                                                                       "seed": seed})})
        (d / "config.toml").write_text(cfg.to_toml())
        dirs.append(d)
    a, b, c = (load_run(d).state for d in dirs)
    assert a == b != c and json.loads(a)["run"]["theta"] == 25.0
    assert load_run(dirs[0] / "analysis").state == a  # the analysis directory given itself
    inputs = store_inputs(dirs, [], tmp_path / "out")
    assert [load_run(inputs / n).state for n in "abc"] == [a, b, c]
    assert [load_run(inputs / n).realisation for n in "abc"] == ["seed 0", "seed 1", "seed 0"]
    _write_run(tmp_path / "bare", _run(25.0, 0.05))
    assert load_run(tmp_path / "bare").state is None
    fitted = []
    for r in _runs():
        _write_run(tmp_path / "fit" / r.name, r)
        fitted.append(str(tmp_path / "fit" / r.name))
    assert main(["rheology", *fitted, "--held-out", *map(str, dirs), "-o",
                 str(tmp_path / "law")]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert re.search(r"^  with the scatter between realisations of a bed, 0\.0028 \(1 dof\): "
                     r"mean [-+]0\.\d{4} \+- 0\.\d{4}, chi2/dof \d\.\d\d over 2 state points",
                     printed, re.M)  # fmt: skip
    import csv

    with open(tmp_path / "law" / "plugs.csv") as fh:
        groups = {row["run"]: row["state_group"] for row in csv.DictReader(fh)}
    assert (groups["a"], groups["b"], groups["c"], groups["th25_A0"]) == ("a", "a", "c",
                                                                          "th25_A0")


def test_a_stored_studys_held_out_test_is_made_again_with_replicates_of_its_beds(tmp_path,
                                                                               capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("held_out_scatter", Path(__file__).parents[
        1] / "reports" / "rheology" / "held_out_scatter.py")  # fmt: skip
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    fitted = []
    for r in _runs():
        _write_run(tmp_path / "fit" / r.name, r)
        fitted.append(str(tmp_path / "fit" / r.name))
    rng = np.random.default_rng(7)
    beds = {"a": (26.0, 0.07), "b": (24.0, 0.03)}
    for name, (theta, A) in beds.items():  # held out, their replicates and two more
        for k, r in enumerate(_realisations(theta, A, 3, name, 0.003, rng=rng)):
            _write_run(tmp_path / f"{name}{k}", r)
    study = tmp_path / "study"
    assert main(["rheology", *fitted, "--held-out", str(tmp_path / "a0"), str(tmp_path / "b0"),
                 "-o", str(study)]) == 0  # fmt: skip
    law_only = json.loads((study / "local_rheology.json").read_text())["held_out_test"]
    capsys.readouterr()
    script.main([str(study), str(tmp_path / "out"),
                 "--replicate", f"{tmp_path / 'a1'}=a0", "--replicate", f"{tmp_path / 'a2'}=a0",
                 "--replicate", f"{tmp_path / 'b1'}=b0", "--run", str(tmp_path / "b2")])
    printed = capsys.readouterr().out
    assert "a1, a realisation of a0: I " in printed
    got = json.loads((tmp_path / "out" / "held_out_scatter.json").read_text())
    sc = got["bed_scatter"]["phi_offset"]
    assert sc["dof"] == 3 and sc["groups"] == 2  # b2, of no known state point: its own bed
    phi = {q["run"]: q["phi_offset"] for q in json.loads((study / "local_rheology.json")
                                                         .read_text())["held_out"] + got["added"]}
    a, b = np.array([phi["a0"], phi["a1"], phi["a2"]]), np.array([phi["b0"], phi["b1"]])
    ss = ((a - a.mean()) ** 2).sum() + ((b - b.mean()) ** 2).sum()
    assert sc["sd"] == pytest.approx(math.sqrt(ss / 3))
    t = got["held_out_test"]["phi_offset"]
    # the law's errors alone, over the 2 beds and their 3 replicates: a bed's scatter
    # looks like a miss, as it did over the 2 beds
    assert t["n"] == 5 and t["chi2_per_dof"] > 30 and law_only["phi_offset"]["n"] == 2
    b = t["with_bed_scatter"]
    assert b["n_state_points"] == 2 and b["chi2_per_dof"] < t["chi2_per_dof"] / 10
    assert "with the scatter between realisations: mean" in printed
    with pytest.raises(SystemExit, match="'zz' is not a run of"):
        script.main([str(study), str(tmp_path / "out"), "--replicate", f"{tmp_path / 'a1'}=zz"])


def test_a_continuation_of_a_bed_adds_nothing_to_its_scatter():
    from dataclasses import replace

    rng = np.random.default_rng(9)
    runs = _runs()
    a, b = _realisations(26.0, 0.07, 2, "a", 0.003, rng=rng)
    a, b = replace(a, realisation="seed 0"), replace(b, realisation="seed 1")
    longer = replace(b, name="b-long", phi=b.phi + 0.004)  # b continued: b's realisation
    lr = LocalRheology().compute(runs, held_out=[a, b, longer])
    assert lr.bed_scatter["phi_offset"]["dof"] == 1
    assert lr.bed_scatter["phi_offset"]["sd"] == pytest.approx(
        abs(lr.held_out[0]["phi_offset"] - lr.held_out[1]["phi_offset"]) / math.sqrt(2))
    assert lr.held_out[2]["realisation"] == "seed 1"
    assert lr.held_out_test["phi_offset"]["with_bed_scatter"]["n_state_points"] == 1
