"""Realisations of one state point (chuteflow.replicates) on synthetic run directories."""

import csv
import json
import math

import numpy as np
import pytest

from chuteflow.cli import main
from chuteflow.config import preset
from chuteflow.replicates import ERROR_KEYS, Replicates, error_ratio, load_realisation


def _run_dir(root, name, plug, plug_err, regime="steady", n_flowing=2521, **sets):
    """A run directory as `chuteflow run` leaves it, its analysis cut to a few numbers."""
    cfg = preset("quick")
    for key, v in sets.items():
        section, k = key.split("__")
        cfg = cfg.model_copy(update={section: getattr(cfg, section).model_copy(update={k: v})})
    d = root / name
    (d / "analysis").mkdir(parents=True)
    (d / "config.toml").write_text(cfg.to_toml())
    (d / "setup.json").write_text(json.dumps({"n_flowing": n_flowing}))
    summary = {"regime": regime, "plug_thickness": plug, "plug_thickness_err": plug_err,
               "omega": {"h/2": 2.0 * plug}, "omega_err": {"h/2": 0.5},
               "linear_share": {"h/2": 0.1 * plug}, "linear_share_err": {"h/2": 0.05},
               "regime_rule": {"ke_per_grain": 3.0 + plug}, "surface_height": 22.0}
    (d / "analysis" / "summary.json").write_text(json.dumps(summary))
    return d


def test_the_schema_gives_every_number_with_an_error_its_error_key():
    assert ERROR_KEYS["plug_thickness"] == "plug_thickness_err"
    assert ERROR_KEYS["omega.h/2"] == "omega_err.h/2"
    assert ERROR_KEYS["stress_fit.omega.h/2"] == "stress_fit.omega_err.h/2"
    assert ERROR_KEYS["approach.gap"] == "approach.gap_err"
    assert not any(k.endswith("_err") for k in ERROR_KEYS)


def test_runs_differing_only_in_seed_stopping_and_engine_are_one_state_point(tmp_path):
    runs = [_run_dir(tmp_path, "a", 4.0, 0.1),
            _run_dir(tmp_path, "b", 4.2, 0.1, run__seed=1, run__max_time=500.0),
            _run_dir(tmp_path, "c", 3.8, 0.1, run__seed=2, engine__threads=1,
                     output__thermo_every=500),
            _run_dir(tmp_path, "d", 4.0, 0.1, run__seed=3),
            _run_dir(tmp_path, "steeper", 4.0, 0.1, run__theta=26.0, run__seed=1),
            _run_dir(tmp_path, "deeper", 4.0, 0.1, n_flowing=3000, run__seed=2),
            _run_dir(tmp_path, "wider_bins", 4.0, 0.1, output__profile_dz=2.0)]
    rep = Replicates().compute([load_realisation(d) for d in runs])
    groups = sorted(rep.groups.values(), key=len)
    assert groups[-1] == ["a", "b", "c", "d"]  # by seed
    assert sorted(g[0] for g in groups[:-1]) == ["deeper", "steeper", "wider_bins"]
    assert all(len(g) == 1 for g in groups[:-1])
    # plug 4.0, 4.2, 3.8, 4.0 quoted +- 0.1: sd 0.163, chi2 = 0 + 4 + 4 + 0 for 3 dof
    (row,) = [r for r in rep.rows if r["key"] == "plug_thickness"]
    assert row["n"] == 4 and row["mean"] == pytest.approx(4.0)
    assert row["sd"] == pytest.approx(math.sqrt(0.08 / 3))
    assert row["quoted"] == pytest.approx(0.1)
    assert row["ratio"] == pytest.approx(math.sqrt(0.08 / 3) / 0.1)
    assert (row["chi2"], row["dof"]) == (pytest.approx(8.0), 3)
    q = rep.pooled["plug_thickness"]
    assert q["ratio"] == pytest.approx(math.sqrt(8 / 3))
    assert q["ratio_lo"] < q["ratio"] < q["ratio_hi"]
    # omega 2 x plug quoted +- 0.5: chi2 = (0.4^2 * 2) / 0.25 = 1.28
    assert rep.pooled["omega.h/2"]["chi2"] == pytest.approx(1.28)
    # a number with no error: its scatter, no ratio
    (ke,) = [r for r in rep.rows if r["key"] == "regime_rule.ke_per_grain"]
    assert ke["sd"] == pytest.approx(row["sd"]) and math.isnan(ke["ratio"])
    assert "regime_rule.ke_per_grain" not in rep.pooled


def test_groups_pool_their_chi2_and_unsteady_runs_are_left_out(tmp_path):
    one = [_run_dir(tmp_path, f"a{s}", p, 0.1, run__seed=s) for s, p in enumerate((4.0, 4.3))]
    two = [_run_dir(tmp_path, f"b{s}", p, 0.2, run__seed=s, contact__A=0.05)
           for s, p in enumerate((2.0, 2.0, 2.6))]
    away = _run_dir(tmp_path, "b9", 9.0, 0.2, regime="unstable", run__seed=9, contact__A=0.05)
    rep = Replicates().compute([load_realisation(d) for d in one + two + [away]])
    assert rep.left_out == {"b9": "regime unstable"}
    # chi2: a: (0.15^2 * 2) / 0.01 = 4.5 (1 dof); b: (0.2^2 * 2 + 0.4^2) / 0.04 = 6 (2 dof)
    q = rep.pooled["plug_thickness"]
    assert (q["chi2"], q["dof"]) == (pytest.approx(10.5), 3)
    assert q["p"] == pytest.approx(0.01476, rel=1e-3)
    kept = Replicates(include_unsteady=True).compute([load_realisation(d) for d in two + [away]])
    assert kept.pooled["plug_thickness"]["dof"] == 3


def test_the_ratio_interval_covers_the_true_factor_68_percent_of_the_time():
    q = error_ratio(3.0, 3)
    assert q["ratio"] == 1.0 and q["p"] == pytest.approx(0.3916, rel=1e-3)
    assert 0.7 < q["ratio_lo"] < 1 < q["ratio_hi"] < 2
    # errors understated by 2: chi2 = 4 x a chi2 draw of 3 dof; the interval holds 2 in 68 %
    rng = np.random.default_rng(2)
    hits = [(lambda q: q["ratio_lo"] <= 2.0 <= q["ratio_hi"])(error_ratio(4 * x, 3))
            for x in rng.chisquare(3, 4000)]
    assert np.mean(hits) == pytest.approx(0.68, abs=0.025)
    wide = error_ratio(300.0, 300)
    assert 0.93 < wide["ratio_lo"] < 1 < wide["ratio_hi"] < 1.07


def test_the_command_writes_the_comparison_and_refuses_what_it_cannot_compare(tmp_path,
                                                                              capsys):
    runs = [_run_dir(tmp_path, f"r{s}", 4.0 + 0.1 * s, 0.05, run__seed=s) for s in range(3)]
    out = tmp_path / "out"
    assert main(["replicates", *map(str, runs), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "theta 25, A 0.1, H 24, 10 x 10 d: r0, r1, r2\n  regime_rule.ke_per_grain: 7.1, " \
        "between realisations +- 0.1 (none quoted)\n  plug_thickness: 4.1, between " \
        "realisations +- 0.1 (quoted +- 0.05; beyond the errors +- 0.087, 68 %: 0.054-0.23)" \
        "\n  linear_share.h/2: 0.41, between realisations +- 0.01 (quoted +- 0.05; none " \
        "beyond the errors)" in text
    assert "  omega.h/2:" not in text  # one realisation's Omega at its bound would rule it
    assert "plug_thickness: scatter / quoted error 2.00" in text
    assert "quoted errors too small (the 68 % interval above 1): plug_thickness\n" in text
    assert "quoted errors too large (below 1): linear_share.h/2, omega.h/2\n" in text
    for f in ("replicates.json", "replicates.csv", "pooled.csv", "replicates.png"):
        assert (out / f).stat().st_size > 0
    stored = json.loads((out / "replicates.json").read_text())
    assert stored["pooled"]["plug_thickness"]["dof"] == 2
    other = _run_dir(tmp_path, "other", 4.0, 0.1, run__theta=27.0)
    for bad, why in (([runs[0], other], "no two share a state point"),
                     ([runs[0]], "at least 2 needed"), ([runs[0], tmp_path], "no config.toml"),
                     ([runs[0], runs[0]], "r0 given twice")):
        assert main(["replicates", *map(str, bad), "-o", str(out)]) == 2
        assert why in capsys.readouterr().err
    with pytest.raises(ValueError, match="not in the results schema"):
        Replicates(keys=("plug_thicknes",))


def test_one_state_points_numbers_scatter_as_their_draws(tmp_path):
    # Realisations drawn with a scatter 3 times the quoted error give a ratio near 3.
    rng = np.random.default_rng(1)
    runs = [_run_dir(tmp_path, f"s{s}", 4.0 + 0.3 * rng.standard_normal(), 0.1, run__seed=s)
            for s in range(40)]
    q = Replicates().compute([load_realisation(d) for d in runs]).pooled["plug_thickness"]
    assert q["ratio_lo"] < 3.0 < q["ratio_hi"] and 2.3 < q["ratio"] < 3.7


def _go_lines(script, tmp_path, *args):
    """NAME -> the `chuteflow run` arguments a report script's `go` lines resolve to, with
    `go`, `chuteflow` and `python` stubbed (nothing runs); ``args`` after the runs' folder."""
    import subprocess

    text = script.read_text().replace('. "$here/../go.sh"', 'go() { echo "GO $*"; }')
    stub = tmp_path / script.parent.name / script.name
    stub.parent.mkdir(parents=True, exist_ok=True)
    stub.write_text("chuteflow() { :; }\npython() { :; }\n" + text)
    runs = tmp_path / f"runs-{script.parent.name}{'-'.join(('', *args))}"
    out = subprocess.run(["bash", str(stub), str(runs), *args], check=True, capture_output=True,
                         text=True).stdout  # fmt: skip
    logs = "".join(p.read_text() for p in sorted(runs.glob("*.log")))
    got = {}
    for line in (out + logs).splitlines():
        if line.startswith("GO "):
            name, *args = line[3:].split()
            args = " ".join(args).replace("--threads 1", "").split()
            got[name] = sorted(zip(args[::2], args[1::2], strict=True))  # the options, in any order
    return got


def test_the_replicates_script_makes_the_rheology_studys_beds_as_that_study_does(tmp_path):
    from pathlib import Path

    reports = Path(__file__).parents[1] / "reports"
    reps = _go_lines(reports / "replicates" / "make.sh", tmp_path)
    rheology = _go_lines(reports / "rheology" / "make.sh", tmp_path)
    assert {"quick", "quick-seed1", "quick-seed2", "quick-seed3"} <= set(reps)
    shared = set(reps) & set(rheology)
    assert {"quick", "h16-th26-A0.1", "h16-th26-A0.1-seed2", "h24-th25-A0.18-seed1"} <= shared
    assert all(reps[n] == rheology[n] for n in shared), [n for n in shared
                                                         if reps[n] != rheology[n]]
    # the seeds differ from their first realisation in run.seed alone
    for name, args in reps.items():
        if "-seed" in name:
            base, seed = name.rsplit("-seed", 1)
            assert args == sorted([*reps[base], ("--set", f"run.seed={seed}")]), name
    # `quick`: the quick job's five seeds alone, each as in the whole script
    quick = _go_lines(reports / "replicates" / "make.sh", tmp_path, "quick")
    assert set(quick) == {"quick", *(f"quick-seed{s}" for s in range(1, 5))}
    assert all(quick[n] == reps[n] for n in quick)
    # `footprint`: the quick job's seeds on 20 x 20 d beside its 10 x 10 ones
    wide = _go_lines(reports / "replicates" / "make.sh", tmp_path, "footprint")
    assert set(wide) == set(quick) | {"quick-L20", *(f"quick-L20-seed{s}" for s in range(1, 4))}
    area = [("--set", "geometry.Lx=20"), ("--set", "geometry.Ly=20")]
    for name, args in wide.items():
        assert args == (sorted([*quick[name.replace("-L20", "")], *area]) if "-L20" in name
                        else quick[name]), name
    # `persistence`: each 20 x 20 d seed 200 tau on from its final state, at fixed length
    long = _go_lines(reports / "replicates" / "make.sh", tmp_path, "persistence")
    assert set(long) == {f"{n}-long" for n in wide if "-L20" in n}
    runs = tmp_path / "runs-replicates-persistence"
    for name, args in long.items():
        assert args == sorted([("--start-from", f"{runs}/{name.removesuffix('-long')}"),
                               ("--set", 'run.until="steps"'), ("--set", "run.steps=2000000")])
    # `crossed`: seed 1's pour on seed 3's base and seed 3's on seed 1's, else as the seeds,
    # each then 100 tau on
    crossed = _go_lines(reports / "replicates" / "make.sh", tmp_path, "crossed")
    runs = tmp_path / "runs-replicates-crossed"
    want = {}
    for s, b in ((1, 3), (3, 1)):
        name = f"quick-L20-seed{s}-base{b}"
        want[name] = sorted([*wide[f"quick-L20-seed{s}"], ("--set", f"run.base_seed={b}")])
        want[f"{name}-long"] = sorted([("--start-from", f"{runs}/{name}"),
                                       ("--set", 'run.until="steps"'),
                                       ("--set", "run.steps=1000000")])  # fmt: skip
    assert crossed == want


def test_a_bed_given_by_its_grains_is_labelled_by_them(tmp_path):
    runs = [_run_dir(tmp_path, f"n{s}", 4.0 + 0.1 * s, 0.1, run__seed=s, geometry__H=None,
                     geometry__N=4000) for s in range(2)]  # fmt: skip
    rep = Replicates().compute([load_realisation(d) for d in runs])
    assert list(rep.groups) == ["theta 25, A 0.1, N 4000, 10 x 10 d"]


def test_a_continuation_of_a_run_is_the_same_realisation_not_a_replicate(tmp_path, capsys):
    a = _run_dir(tmp_path, "a", 4.0, 0.1)
    b = _run_dir(tmp_path, "b", 4.4, 0.1, run__seed=1)
    longer = _run_dir(tmp_path, "a-long", 4.1, 0.1, run__start_from=str(a))
    again = _run_dir(tmp_path, "a-again", 4.2, 0.1, run__start_from=str(longer))
    twin = _run_dir(tmp_path, "a-twin", 4.0, 0.1)  # from rest with a's seed: a's copy
    gone = _run_dir(tmp_path, "c", 3.9, 0.1, run__start_from=str(tmp_path / "nowhere"))
    tiled = _run_dir(tmp_path, "a-tiled", 4.3, 0.1, run__start_from=str(a), run__seed=5,
                     run__replicate=(2, 1))
    got = {d.name: load_realisation(d).realisation for d in (a, b, longer, again, gone, tiled)}
    assert got == {"a": "seed 0", "b": "seed 1", "a-long": "seed 0", "a-again": "seed 0",
                   "c": "from nowhere", "a-tiled": "seed 0, tiled 2 x 1, seed 5"}
    rep = Replicates().compute([load_realisation(d) for d in (a, b, longer, again, twin, gone)])
    assert rep.groups == {"theta 25, A 0.1, H 24, 10 x 10 d": ["a", "c", "b"]}  # by seed
    assert rep.left_out == {n: "the same realisation as a (seed 0)"
                            for n in ("a-long", "a-again", "a-twin")}  # fmt: skip
    assert main(["replicates", str(a), str(longer), str(b), "-o", str(tmp_path / "o")]) == 0
    assert "a-long left out (the same realisation as a (seed 0))\n" in capsys.readouterr().err


def test_realisation_sd_recovers_the_scatter_the_quoted_errors_do_not_hold():
    from chuteflow.replicates import realisation_sd

    rng = np.random.default_rng(5)
    est, covered = [], 0
    trials = 300
    for _ in range(trials):
        e = rng.uniform(0.05, 0.15, 5)  # each run's own error, right as quoted
        y = 4.0 + rng.normal(0, 0.3, 5) + e * rng.standard_normal(5)
        s, lo, hi = realisation_sd(y, e)
        assert 0.0 <= lo <= s <= hi
        est.append(s)
        covered += lo <= 0.3 <= hi
    assert 0.25 < np.median(est) < 0.35
    assert 0.6 < covered / trials < 0.76  # the Q-profile's 68 % interval
    # Realisations that scatter only as their errors say: most read no scatter beyond them.
    none = [realisation_sd(1.0 + 0.1 * rng.standard_normal(5), np.full(5, 0.1))[0]
            for _ in range(200)]  # fmt: skip
    assert np.mean(np.array(none) == 0.0) > 0.5


def test_replicates_rows_say_how_far_realisations_scatter_beyond_their_errors(tmp_path):
    rng = np.random.default_rng(2)
    runs = [_run_dir(tmp_path, f"s{s}", 4.0 + 0.5 * rng.standard_normal(), 0.1, run__seed=s)
            for s in range(12)]
    rep = Replicates().compute([load_realisation(d) for d in runs])
    row = next(r for r in rep.rows if r["key"] == "plug_thickness")
    assert row["beyond_lo"] < 0.5 < row["beyond_hi"] and row["beyond"] > 0.3


def test_the_footprint_script_sets_two_footprints_scatters_side_by_side(tmp_path, capsys):
    import csv
    import importlib.util
    from pathlib import Path

    from scipy import stats

    path = Path(__file__).parents[1] / "reports" / "replicates" / "footprint.py"
    spec = importlib.util.spec_from_file_location("footprint", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    small = [4.0, 4.6, 3.4, 4.0, 4.3]  # sd 0.45
    large = [4.5, 4.8, 4.2, 4.5]  # sd 0.245, its mean 0.44 above
    runs = [_run_dir(tmp_path, f"s{k}", p, 0.1, run__seed=k) for k, p in enumerate(small)]
    runs += [_run_dir(tmp_path, f"w{k}", p, 0.05, run__seed=k, geometry__Lx=20.0,
                      geometry__Ly=20.0) for k, p in enumerate(large)]  # fmt: skip
    out = tmp_path / "rep"
    assert main(["replicates", *map(str, runs[::-1]), "-o", str(out)]) == 0
    with open(out / "replicates.csv", newline="") as f:
        table, ratio_area = script.compare(list(csv.DictReader(f)))
    assert ratio_area == 4.0  # the groups ordered by area, whatever the runs' order
    row = next(r for r in table if r["key"] == "plug_thickness")
    sa, sb = np.std(small, ddof=1), np.std(large, ddof=1)
    assert (row["n_small"], row["n_large"]) == (5, 4)
    assert row["sd_ratio"] == pytest.approx(sa / sb)
    assert row["sd_ratio_lo"] < sa / sb < row["sd_ratio_hi"]
    f = (sa / sb) ** 2
    assert row["p_equal"] == pytest.approx(2 * stats.f.sf(f, 4, 3))
    assert row["p_area"] == pytest.approx(2 * min(stats.f.cdf(f / 4, 4, 3), stats.f.sf(f / 4,
                                                                                      4, 3)))
    assert row["mean_diff"] == pytest.approx(np.mean(small) - np.mean(large))
    assert row["p_means"] == pytest.approx(stats.ttest_ind(small, large, equal_var=False).pvalue)
    assert (row["quoted_small"], row["quoted_large"]) == (0.1, 0.05)
    # the 68 % interval of the ratio covers the true ratio about 68 % of the time
    rng = np.random.default_rng(3)
    hits = 0
    for _ in range(400):
        a, b = rng.normal(0, 2.0, 5), rng.normal(0, 1.0, 4)
        rows = [{"group": g, "key": "x", "unit": "1", "n": str(len(v)), "mean": str(v.mean()),
                 "sd": str(v.std(ddof=1)), "quoted": ""}
                for g, v in (("p, 10 x 10 d", a), ("p, 20 x 20 d", b))]  # fmt: skip
        (r,) = script.compare(rows)[0]
        hits += r["sd_ratio_lo"] < 2.0 < r["sd_ratio_hi"]
    assert 0.6 < hits / 400 < 0.76
    with pytest.raises(ValueError, match="2 needed"):
        script.compare([{**rows[0], "group": "q, 5 x 5 d"}, *rows])


def _persistence_script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "reports" / "replicates" / "persistence.py"
    spec = importlib.util.spec_from_file_location("persistence", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    return script


def _continued_run(root, name, levels, seed, t_stop=250.0, t_end=450.0, wander=0.05):
    """A run that stopped steady at ``t_stop`` (window the last 60 tau) and its continuation
    to ``t_end`` (RUN-long), its KE per grain levels[0] before the stop and levels[1] after,
    with AR(1) noise of ``wander`` correlated over 15 tau."""
    from helpers import ke_series

    t, e, _ = ke_series(lambda t: np.where(t <= t_stop, levels[0], levels[1]), t_end=t_end,
                        noise=wander, corr=15.0, seed=seed)  # fmt: skip
    parent = _run_dir(root, name, 4.5, 0.1)
    cont = root / f"{name}-long"
    cont.mkdir()
    cfg = preset("quick")
    cfg = cfg.model_copy(update={"run": cfg.run.model_copy(update={"start_from": str(parent)})})
    (cont / "config.toml").write_text(cfg.to_toml())
    for d, sel in ((parent, t <= t_stop + 1e-9), (cont, t > t_stop + 1e-9)):
        rows = ["step,time,phase,ke_per_grain"] + [f"{round(x * 1e4)},{x:.1f},flow,{float(y)!r}"
                                                  for x, y in zip(t[sel], e[sel], strict=True)]
        (d / "thermo.csv").write_text("\n".join(rows) + "\n")
    win = (t > t_stop - 60.0) & (t <= t_stop + 1e-9)
    summary = json.loads((parent / "analysis" / "summary.json").read_text())
    summary.update(steady_window=[t_stop - 60.0, t_stop],
                   regime_rule={"ke_per_grain": float(e[win].mean()), "ke_per_grain_err": 0.02})
    (parent / "analysis" / "summary.json").write_text(json.dumps(summary))
    return parent


def test_the_persistence_script_tells_a_level_of_its_own_from_a_wander(tmp_path, capsys):
    script = _persistence_script()
    # Levels 3 % apart, a 5 % wander: over 260 tau each run's mean is known to ~1.5 %.
    own = [_continued_run(tmp_path / "own", f"r{k}", (lv, lv), seed=k)
           for k, lv in enumerate((2.85, 2.95, 3.05, 3.15))]  # fmt: skip
    script.main([*map(str, own), "-o", str(tmp_path / "out-own")])
    text = capsys.readouterr().out
    assert "keeps a level of its own" in text
    rows = list(csv.DictReader(open(tmp_path / "out-own" / "persistence.csv")))
    assert [r["name"] for r in rows] == ["r0", "r1", "r2", "r3"]
    t_int = float(rows[0]["t_int"])
    assert 18 < t_int < 45  # 30 tau for AR(1) noise correlated over 15 tau
    for r, lv in zip(rows, (2.85, 2.95, 3.05, 3.15), strict=True):
        assert float(r["ke_cont"]) == pytest.approx(lv, abs=3 * float(r["ke_cont_err"]))
        assert float(r["cont_time"]) == pytest.approx(199.9)
        assert float(r["ke_cont_err"]) == pytest.approx(
            float(r["sd"]) * math.sqrt(t_int / float(r["cont_time"])))
    assert (tmp_path / "out-own" / "persistence.png").stat().st_size > 10_000
    # One level: the runs' long means agree, over sets of four the chi^2 test is calibrated.
    rng_seeds = range(100, 124)
    small_p = 0
    for s in rng_seeds:
        runs = [script.load(_continued_run(tmp_path / f"one{s}", f"r{k}", (3.0, 3.0),
                                           seed=10 * s + k), "-long") for k in range(4)]
        small_p += script.measure(runs)["between"]["p"] < 0.05
    assert small_p <= 4, small_p  # 5 % of 24 expected, about 1
    # A KE still rising after the stop: the continuation above its window in every run.
    rise = [_continued_run(tmp_path / "rise", f"r{k}", (3.0, 3.3), seed=50 + k)
            for k in range(4)]
    m = script.measure([script.load(r, "-long") for r in rise])
    assert m["rise"] == pytest.approx(0.1, abs=3 * m["rise_err"]) and m["rise"] > 3 * m["rise_err"]
    # What the script cannot compare, it refuses.
    with pytest.raises(SystemExit, match="missing"):
        script.main([str(own[0]), str(_run_dir(tmp_path, "lone", 4.5, 0.1))])
    with pytest.raises(SystemExit, match="not steady"):
        bad = _continued_run(tmp_path / "bad", "u", (3.0, 3.0), seed=1)
        summary = json.loads((bad / "analysis" / "summary.json").read_text())
        (bad / "analysis" / "summary.json").write_text(json.dumps({**summary,
                                                                   "regime": "unstable"}))
        script.main([str(own[0]), str(bad)])


def test_a_run_on_another_seeds_base_is_another_realisation_of_the_state_point(tmp_path):
    from chuteflow.replicates import realisation, state_point

    own = _run_dir(tmp_path, "own", 4.5, 0.1, run__seed=2, run__base_seed=2)
    other = _run_dir(tmp_path, "other", 4.7, 0.1, run__seed=2, run__base_seed=5)
    assert realisation(own) == "seed 2"  # base_seed = seed: the run without it
    assert realisation(other) == "seed 2, the base of seed 5"
    assert state_point(own) == state_point(other)
    rep = Replicates().compute([load_realisation(own), load_realisation(other)])
    assert list(rep.groups.values()) == [["own", "other"]] and not rep.left_out


def test_the_crossed_script_says_whether_a_level_follows_its_base_or_its_pour(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "reports" / "replicates" / "crossed.py"
    spec = importlib.util.spec_from_file_location("crossed", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)

    def run(name, seed, base, ke, plug, slip):
        d = _run_dir(tmp_path, name, plug, 0.1, run__seed=seed, run__base_seed=base)
        summary = json.loads((d / "analysis" / "summary.json").read_text())
        summary.update(regime_rule={"ke_per_grain": ke, "ke_per_grain_err": 0.02},
                       modified_bagnold={"v_slip": slip, "v_slip_err": 0.01})
        (d / "analysis" / "summary.json").write_text(json.dumps(summary))
        return d

    runs = [run("s1", 1, None, 3.10, 4.8, 0.05), run("s3", 3, None, 2.80, 4.4, 0.03),
            run("s1b3", 1, 3, 2.83, 4.75, 0.031), run("s3b1", 3, 1, 2.95, 4.6, 0.09)]
    out = tmp_path / "out"
    script.main([*map(str, runs), "-o", str(out)])
    rows = {(r["run"], r["number"]): r for r in csv.DictReader(open(out / "crossed.csv"))}
    ke = rows[("s1b3", "regime_rule.ke_per_grain")]
    assert (ke["pour_run"], ke["base_run"], ke["follows"]) == ("s1", "s3", "base")
    assert float(ke["minus_pour_sigma"]) == pytest.approx(-0.27 / math.hypot(0.02, 0.02))
    assert rows[("s1b3", "plug_thickness")]["follows"] == "pour"  # 4.75: 0.35 d from s3's
    assert rows[("s3b1", "regime_rule.ke_per_grain")]["follows"] == "neither"
    assert rows[("s3b1", "modified_bagnold.v_slip")]["follows"] == "neither"
    assert "follows base" in capsys.readouterr().out
    # With the wander measured: a continued seed's level is its continuation's, and every
    # window's error is at least a window's from the wander.
    pers = tmp_path / "persistence.csv"
    pers.write_text("name,ke_cont,ke_cont_err,ke_window_err_wander\n"
                    "s1,3.00,0.02,0.05\ns3,2.90,0.02,0.04\n")
    script.main([*map(str, runs), "--persistence", str(pers), "-o", str(out)])
    ke = {r["run"]: r for r in csv.DictReader(open(out / "crossed.csv"))
          if r["number"] == "regime_rule.ke_per_grain"}  # fmt: skip
    wander = math.sqrt((0.05**2 + 0.04**2) / 2)  # the windows' rms, above their quoted 0.02
    assert float(ke["s1b3"]["pour_value"]) == 3.00
    assert float(ke["s1b3"]["err"]) == pytest.approx(wander)
    assert float(ke["s3b1"]["err"]) == pytest.approx(wander)
    # 2.83 +- 0.045: 3.4 sigma from its pour's 3.00, 1.4 from its base's 2.90
    assert ke["s1b3"]["follows"] == "base"
    assert float(ke["s1b3"]["minus_base_sigma"]) == pytest.approx(-0.07 / math.hypot(wander,
                                                                                    0.02))
    with pytest.raises(SystemExit, match="needs both seeds"):
        script.main([str(runs[0]), str(runs[2]), "-o", str(out)])
