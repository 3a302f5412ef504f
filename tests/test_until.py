"""Runs that stop when their regime is known (run.until = "steady") and continuations
(run.start_from): the judge on series of known shape, then real beds."""

import json

import helpers
import numpy as np
import pytest
from helpers import assert_same_final_state, ke_series, whole_and_resumed

from chuteflow import ConfigError, continuation
from chuteflow.analysis import judge_as_it_runs, judge_until, ke_trend, runaway
from chuteflow.analyze import analyze_run
from chuteflow.cli import main
from chuteflow.config import load, tomllib
from chuteflow.engine import Simulation
from chuteflow.files import read_csv
from chuteflow.io import read_thermo
from chuteflow.runner import run_job


def tiny(**over):
    """helpers.tiny without cohesion or snapshots, lifetimes over the last 0.05 tau."""
    out = {"contact": {"A": 0.0}, "output": {"dump_every": 0, "lifetime_time": 0.05}}
    for k, v in over.items():
        out[k] = {**out.get(k, {}), **v}
    return helpers.tiny(**out)


# --- the judge, on series of known shape ---------------------------------------------------


def test_ke_trend_error_is_honest_for_a_flat_noisy_series():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 50, 501)
    rels = np.array([ke_trend(t, 2.0 + rng.normal(0, 0.1, t.size))[:2] for _ in range(200)])
    # The fitted change scatters about zero by its quoted error (within 40 %).
    assert abs(rels[:, 0].mean()) < 3 * rels[:, 1].mean() / np.sqrt(200)
    assert 0.6 < rels[:, 0].std() / rels[:, 1].mean() < 1.4


def test_judge_stops_an_approach_to_steady_flow_inside_its_flat_part():
    rng = np.random.default_rng(1)
    t = np.arange(0.1, 400, 0.1)
    ke = 2.0 * (1 - np.exp(-t / 40.0)) ** 2 * (1 + rng.normal(0, 0.02, t.size))
    vx = np.sqrt(ke)
    v, t_stop = judge_as_it_runs(t, ke, vx, average_time=50.0)
    assert v.regime == "steady"
    # KE within 5 % of its plateau over the whole window: 2 (1 - e^(-t/40))^2 > 0.95 * 2.
    t_flat = -40.0 * np.log(1 - np.sqrt(0.95))
    assert t_stop - 50.0 > t_flat * 0.8
    assert t_stop < 300.0  # and not long after


def test_judge_stops_a_pile_as_no_flow_and_a_runaway_as_unstable():
    t = np.arange(0.1, 100, 0.1)
    pile = 1e-3 * np.exp(-t / 2.0)
    v, t_stop = judge_as_it_runs(t, pile, np.sqrt(pile), average_time=50.0)
    assert v.regime == "no_flow" and t_stop < 15.0
    # Constant acceleration (beyond the steepest steady angle): v = 0.1 t.
    t = np.arange(0.1, 400, 0.1)
    vx = 0.1 * t
    v, t_stop = judge_as_it_runs(t, 0.5 * vx**2, vx, average_time=30.0)
    assert v.regime == "unstable" and t_stop <= 201.0  # 4 spans of 50 tau
    assert runaway(t[:2100], 0.5 * vx[:2100] ** 2, vx[:2100], 30.0)


def test_the_approach_rule_waits_for_a_slow_creep_the_trend_rule_lets_pass():
    for seed in (1, 2):
        # KE = 10 (1 - e^(-t/120)): over 50 tau the trend is under 5 % long before the KE is
        # within 5 % of 10.
        t, ke, true = ke_series(lambda t: 10.0 * (1 - np.exp(-t / 120.0)), t_end=800.0,
                                seed=seed)  # fmt: skip
        gaps, stops = [], []
        for rule in ("trend", "approach"):
            v, t_stop = judge_as_it_runs(t, ke, np.sqrt(ke), 50.0, rule=rule)
            assert v.regime == "steady", (rule, v.reason)
            window = (t > t_stop - 50.0) & (t <= t_stop)
            gaps.append(1 - true[window].mean() / 10.0)
            stops.append(t_stop)
        assert "approach levelled" in v.reason
        assert stops[1] > stops[0] and gaps[0] > 0.06 and gaps[1] < 0.055, (stops, gaps)
        # tried on a grid of the flow clock: tenths of average_time
        assert stops[1] == pytest.approx(5.0 * round(stops[1] / 5.0), abs=0.11)
    with pytest.raises(ValueError, match="rule = 'flat'"):
        judge_until(t, ke, ke, 50.0, rule="flat")


def test_a_slow_approach_is_not_called_a_runaway():
    t = np.arange(0.1, 600, 0.1)
    vx = 5.0 * (1 - np.exp(-t / 150.0))  # halves every ~100 tau, as SPEC §9's 36 d bed
    for k in range(1000, t.size, 500):
        assert not runaway(t[:k], 0.5 * vx[:k] ** 2, vx[:k], average_time=50.0)
    v, _ = judge_as_it_runs(t, 0.5 * vx**2, vx, average_time=50.0)
    assert v is None or v.regime == "steady"


# --- real beds ----------------------------------------------------------------------------


def _halt(out):
    return json.loads((out / "halt.json").read_text())


@pytest.mark.slow
def test_a_pile_stops_early_as_no_flow(tmp_path):
    cfg = tiny(run={"theta": 8.0, "until": "steady", "max_time": 200.0, "average_time": 20.0})
    out = run_job(cfg, tmp_path / "pile", progress=False)
    h = _halt(out)
    assert h["regime"] == "no_flow" and not h["max_time_reached"]
    assert h["flow_time"] < 20.0  # long before max_time
    s = json.loads((out / "analysis" / "summary.json").read_text())
    assert s["regime"] == "no_flow" and s["until"]["reason"].startswith("KE per grain")


@pytest.mark.slow
def test_an_accelerating_bed_stops_unstable_at_max_time(tmp_path):
    # Freshly tilted far beyond any steady angle: it is still speeding up at max_time.
    cfg = tiny(geometry={"H": 6.0}, run={"theta": 35.0, "until": "steady", "max_time": 4.0,
                                         "average_time": 2.0, "stop_runaway": False,
                                         "settle_max_time": 8.0},
               output={"lifetime_time": 0.5, "thermo_every": 200})  # fmt: skip
    out = run_job(cfg, tmp_path / "steep", progress=False)
    h = _halt(out)
    assert h["regime"] == "unstable" and h["max_time_reached"] and not h["settled"]
    assert h["flow_time"] == pytest.approx(4.0)
    th = read_thermo(out / "thermo.csv")
    ke = th["ke_per_grain"][th["phase"] == "flow"]
    assert ke[-1] > 1.5 * ke[ke.size // 2]
    s = json.loads((out / "analysis" / "summary.json").read_text())
    assert s["regime"] == "unstable" and s["regime_rule"]["basis"] == h["basis"] == "trend"
    # A verdict at max_time is the end-of-run rule's, which the analysis applies afresh to the
    # same window: a run judged by an older rule gets today's; its own verdict stays in until.
    (out / "halt.json").write_text(json.dumps({**h, "regime": "no_flow"}))
    s = analyze_run(out)
    assert s["regime"] == "unstable" and s["until"]["regime"] == "no_flow"
    assert s["regime_rule"]["window"] == pytest.approx(h["window"])


@pytest.mark.slow
def test_a_small_bed_that_settles_stops_steady_with_its_window_in_the_flat_part(tmp_path):
    # 5 x 5 x 10 d at 25 deg with a restitution of 0.6 (gamma_n = 200) levels off at a KE per
    # grain of ~0.8 after ~60 tau; judged at 10 % over 10 tau, as a 290-grain bed's KE
    # fluctuates by ~5 % per block. One thread: the same realisation on any machine.
    cfg = tiny(contact={"gamma_n": 200.0},
               geometry={"H": 10.0}, run={"theta": 25.0, "until": "steady", "max_time": 150.0,
                                          "average_time": 10.0, "steady_tol": 0.1, "seed": 3,
                                          "settle_max_time": 5.0},
               output={"lifetime_time": 2.0, "thermo_every": 1000, "profile_window": 100,
                       "checkpoint_every": 100000}, engine={"threads": 1})  # fmt: skip
    out = run_job(cfg, tmp_path / "flat", progress=False)
    h = _halt(out)
    assert h["regime"] == "steady" and h["settled"] and not h["max_time_reached"]
    t0, t1 = h["window"]  # the 10 tau judged steady and the 2 tau of lifetimes after them
    assert t1 - t0 == pytest.approx(12.0, abs=0.15)  # to the thermo row after 2 tau
    assert h["t_reached"] == pytest.approx(t1 - 2.0, abs=0.15)
    th = read_thermo(out / "thermo.csv")
    flow = th["phase"] == "flow"
    t, ke = th["time"][flow], th["ke_per_grain"][flow]
    inside = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    judged = (t >= t0 - 1e-9) & (t <= h["t_reached"] + 1e-9)
    # Flat: a plain line through the span judged changes by under the tolerance (and the whole
    # window, with the lifetimes' 2 tau, by under twice that), ...
    for sel, tol in ((judged, 0.1), (inside, 0.2)):
        slope = np.polyfit(t[sel], ke[sel], 1)[0]
        assert abs(slope * np.ptp(t[sel])) / ke[sel].mean() < tol
    # ... and past the start-up: the KE of the window is well above that of the first tenth.
    early = t < t[0] + 0.1 * (t1 - t[0])
    assert ke[inside].mean() > 2 * ke[early].mean()
    # The lifetimes were sampled inside the window; the analysis averaged that window.
    assert t0 <= h["lifetimes_from"] <= t1 - 2.0 + 1e-6
    s = json.loads((out / "analysis" / "summary.json").read_text())
    assert s["regime"] == "steady" and s["steady_window"][0] >= t0 - 1.0
    assert s["steady_window"][1] == pytest.approx(t1, abs=0.01)
    lt = s["contact_lifetimes"]
    assert lt["n_closed"] > 0
    # Their survival, the open contacts censored, with errors from blocks of start time
    # (which the run writes) within the span sampled.
    assert 0 < lt["survival_0.3tau"] <= 1 and lt["survival_0.3tau_err"] > 0
    assert "jackknife" in lt["survival_error_from"]
    _, rows = read_csv(out / "contact_lifetimes.csv")
    assert np.all((rows["start"] >= h["lifetimes_from"] - 1e-6) & (rows["start"] <= t1 + 1e-6))
    assert (out / "analysis" / "contact_survival.csv").exists()
    # The clusters of long-lived contacts, from the same last lifetime_time (once per tau).
    c = s["contact_clusters"]
    assert c["snapshots"] == 2 and c["grains"] == cfg.geometry.n_flowing()
    assert 0 < c["fraction_of_grains"] <= 1 and c["largest"] >= 2
    assert (out / "analysis" / "contact_clusters.png").exists()
    # The bed's touching contacts by height, over the same span: every height of the bed.
    _, bed = read_csv(out / "contact_lifetimes_bed.csv")
    assert np.all((bed["start"] >= h["lifetimes_from"] - 1e-6) & (bed["start"] <= t1 + 1e-6))
    z = bed["z"] - json.loads((out / "setup.json").read_text())["base_top"]
    assert z.min() < 1.0 and z.max() > s["surface_height"] - 2.0
    by = s["contact_survival_by_height"]
    assert by["flowing"]["n"] > 100 and 0 < by["flowing"]["survival"] <= 1
    _, rows = read_csv(out / "analysis" / "contact_survival_by_height.csv")
    assert rows["n"].sum() == bed["duration"].size
    assert (out / "analysis" / "contact_survival_by_height.png").exists()
    # Their normals, unit vectors pointing up, and how the flowing layer's form and break.
    for w in "01":
        n = np.stack([bed[f"n{c}{w}"] for c in "xyz"], axis=1)
        assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5) and n[:, 2].min() >= 0
    o = s["contact_orientation"]
    assert o["n_births"] > 100 and 0 <= o["births.axis"] < 180 and o["births.axis_err"] > 0
    assert 0 < o["deaths.anisotropy"] < 1 and o["n_deaths"] <= o["n_births"]
    assert (out / "analysis" / "contact_orientation.png").exists()
    # The touching contacts' fabric over the averaging window (the profiles'): in a sheared
    # layer with v_x rising with height, contacts and the contact stress both lie along the
    # compressive quadrant.
    f = s["contact_fabric"]
    assert 0 < f["anisotropy"] < 1 and f["anisotropy_err"] > 0
    assert 90 < f["axis"] < 180 and 90 < f["stress_axis"] < 180
    assert 0 < f["share"] and (out / "analysis" / "contact_fabric.png").exists()


def test_the_approach_rule_stops_a_real_bed_no_sooner_than_the_trend_and_levelled(tmp_path):
    # The bed above, with run.steady_rule = "approach".
    cfg = tiny(contact={"gamma_n": 200.0},
               geometry={"H": 10.0}, run={"theta": 25.0, "until": "steady", "max_time": 150.0,
                                          "average_time": 10.0, "steady_tol": 0.1, "seed": 3,
                                          "settle_max_time": 5.0, "steady_rule": "approach"},
               output={"lifetime_time": 2.0, "thermo_every": 1000, "profile_window": 100,
                       "checkpoint_every": 100000}, engine={"threads": 1})  # fmt: skip
    out = run_job(cfg, tmp_path / "approach", progress=False)
    h = _halt(out)
    assert h["regime"] == "steady" and not h["max_time_reached"], h["reason"]
    assert "approach levelled" in h["reason"]
    th = read_thermo(out / "thermo.csv")
    flow = th["phase"] == "flow"
    t, ke, vx = th["time"][flow], th["ke_per_grain"][flow], th["vx_mean"][flow]
    t_tilt = t[0] - (t[1] - t[0])
    # The trend rule alone would have stopped on the same trajectory no later.
    v, t_trend = judge_as_it_runs(t - t_tilt, ke, vx, 10.0, 0.1)
    assert v.regime == "steady" and t_trend + t_tilt <= h["t_reached"] + 1e-6
    summary = json.loads((out / "analysis" / "summary.json").read_text())
    a = summary["approach"]
    assert a["state"] in ("levelled", "approaching") and abs(a["gap"]) < 0.1
    # The window's KE with its error: at least the approach fit's and the wander's.
    rule = summary["regime_rule"]
    assert rule["ke_per_grain_err"] >= a["window_ke_err"] > 0
    if a["wander"] is not None:
        assert rule["ke_per_grain_err"] >= a["wander"] * rule["ke_per_grain"] - 1e-12
    # chuteflow steadiness on the run directory: the same fit on the same window.
    from chuteflow.analyze import steadiness

    (row,) = steadiness(out, tol=0.1)
    assert row["state"] == a["state"] and row["gap"] == pytest.approx(a["gap"], rel=1e-9)


def test_more_windows_after_steady_run_on_and_extend_a_finished_run_bit_for_bit(tmp_path):
    # The settling bed above, run on for 3 windows once judged steady: the last one is
    # averaged, the two before it give the errors their scatter between windows. The same
    # run stopped after 1 window and extended to 3 ends the same, bit for bit.
    def cfg(windows):
        return tiny(contact={"gamma_n": 200.0}, geometry={"H": 10.0},
                    run={"theta": 25.0, "until": "steady", "max_time": 150.0,
                         "average_time": 10.0, "steady_tol": 0.1, "seed": 3,
                         "settle_max_time": 5.0, "steady_windows": windows},
                    output={"lifetime_time": 2.0, "thermo_every": 1000, "profile_window": 100,
                            "checkpoint_every": 100000, "lifetime_probe_every": 5.0},
                    engine={"threads": 1})  # fmt: skip

    three = run_job(cfg(3), tmp_path / "three", progress=False)
    one = run_job(cfg(1), tmp_path / "ext", progress=False, analyze=False)
    h1, h3 = _halt(one), _halt(three)
    assert h1["regime"] == h3["regime"] == "steady" and not h3["max_time_reached"]
    assert h3["t_reached"] == h1["t_reached"]  # the same verdict, the same trajectory
    t0, t1 = h3["window"]
    assert t0 == pytest.approx(h3["t_reached"] + 10.0, abs=1e-6)  # the third window's start
    assert t1 - t0 == pytest.approx(12.0, abs=0.15)
    assert t0 <= h3["lifetimes_from"] <= t1 - 2.0 + 1e-6
    s = json.loads((three / "analysis" / "summary.json").read_text())
    ws = s["window_scatter"]
    assert ws["n"] >= 3 and ws["stretches"][1] == pytest.approx([2 * t0 - t1, t0], abs=1e-6)
    # The lifetime probes: 2 tau of contacts from every 5 tau of the flow, those of the
    # levelled flow before the window's own contacts measured again; every contact error is
    # at least their scatter, and the scatter is that of the numbers the probes give.
    from chuteflow.analysis import average_windows
    from chuteflow.analyze import bed_contacts, contact_numbers
    from chuteflow.measure import read_profiles
    from chuteflow.results import PROBE_ERRORS, lookup

    t_tilt = h3["window"][1] - h3["flow_time"]  # the thermo clock at the tilt
    probes = sorted(int(f.name.split(".")[1]) for f in (three / "probes").glob("*bed*.csv"))
    assert probes == list(range(1, len(probes) + 1)) and len(probes) >= 10
    for k in (1, probes[-1]):
        _, c = read_csv(three / "probes" / f"contact_lifetimes.{k}.csv")
        assert t_tilt + 5.0 * k < c["start"].min() < c["start"].max() <= t_tilt + 5.0 * k + 2.0
    lp = s["lifetime_probes"]
    assert lp["n"] == len(lp["probes"]) + 1 >= 3 and lp["probes"][-1][2] < h3["lifetimes_from"]
    setup = json.loads((three / "setup.json").read_text())
    p = average_windows(read_profiles(three / "profiles.csv"), t0, setup["base_top"], t1)
    values = {key: [lookup(s, key)] for key in PROBE_ERRORS}
    for k, *_ in lp["probes"]:
        part, _ = contact_numbers(read_csv(three / "probes" / f"contact_lifetimes.{k}.csv")[1],
                                  bed_contacts(three / "probes" / f"contact_lifetimes_bed.{k}.csv"),
                                  setup["base_top"], p, s["plug_thickness"])  # fmt: skip
        for key in PROBE_ERRORS:
            values[key].append(lookup(part, key))
    widened = 0
    for key, err in PROBE_ERRORS.items():
        x = np.array([np.nan if v is None else v for v in values[key]], float)
        x = x[np.isfinite(x)]
        if x.size >= 3 and lp["sd"].get(key) is not None:
            assert lp["sd"][key] == pytest.approx(np.std(x, ddof=1), rel=1e-9), key
            assert lookup(s, err) >= lp["sd"][key] * (1 - 1e-12), key
            widened += lookup(s, err) == lp["sd"][key]
    assert widened >= 1
    ext = run_job(cfg(3), one, resume=True, progress=False, analyze=False)
    assert_same_final_state(three, ext)
    for f in ("thermo.csv", "profiles.csv", "halt.json", "contact_lifetimes.csv",
              *(f"probes/contact_lifetimes{b}.{k}.csv" for k in probes for b in ("", "_bed"))):
        assert (three / f).read_text() == (ext / f).read_text(), f
    # Fewer windows than the run already has: refused, before any work.
    with pytest.raises(ConfigError, match="run.steady_windows may change"):
        run_job(cfg(2), ext, resume=True, progress=False)


def test_resume_of_an_until_steady_run_is_bit_identical(tmp_path):
    # steady_tol tiny: never judged steady before max_time, whatever the trajectory's details.
    cfg = tiny(run={"theta": 40.0, "until": "steady", "max_time": 0.6, "average_time": 0.2,
                    "stop_runaway": False, "steady_tol": 1e-9},
               output={"lifetime_time": 0.05, "thermo_every": 100, "checkpoint_every": 700,
                       "lifetime_probe_every": 0.1})
    whole, cut = whole_and_resumed(cfg, tmp_path, stop_after=2500)
    assert_same_final_state(whole, cut)
    # The cut falls inside the second probe (the checkpoint at 2100 steps, 0.21 tau of flow).
    probes = [f"probes/contact_lifetimes{b}.{k}.csv" for k in range(1, 6) for b in ("", "_bed")]
    for f in ("thermo.csv", "profiles.csv", "halt.json", "contact_lifetimes.csv",
              "contact_clusters.csv", "contact_lifetimes_bed.csv", *probes):
        assert (whole / f).read_text() == (cut / f).read_text(), f
    # A longer max_time carries on from where max_time stopped it, judging as it goes.
    assert _halt(whole)["max_time_reached"]
    longer = cfg.model_copy(update={"run": cfg.run.model_copy(update={"max_time": 0.8})})
    ext = run_job(longer, tmp_path / "cut", resume=True, progress=False)
    h = _halt(ext)
    assert 0.6 < h["flow_time"] <= 0.8 + 1e-9
    assert h["regime"] == "steady" or h["flow_time"] == pytest.approx(0.8)


def test_a_continued_run_starts_from_its_parents_final_state(tmp_path, capsys):
    whole = run_job(tiny(run={"steps": 3000}), tmp_path / "whole", progress=False, analyze=False)
    parent = run_job(tiny(run={"steps": 2000}), tmp_path / "parent", progress=False,
                     analyze=False)  # fmt: skip
    # The same law: the continuation is the longer run, bit for bit.
    same = tiny(run={"steps": 1000, "start_from": str(parent)})
    capsys.readouterr()
    child = run_job(same, tmp_path / "child", progress=False, analyze=False)
    assert_same_final_state(whole, child)
    info = json.loads((child / "setup.json").read_text())
    assert info["start_from"] == str(parent.resolve())
    assert info["start_from_flow_time"] == pytest.approx(0.2)
    assert info["changed_from_parent"] == {}
    assert "with its contact law, slope and time step" in capsys.readouterr().err
    # On the command line with no file or preset it builds on the parent's configuration:
    # the same bit for bit, the geometry and A = 0 the parent's, not the quick preset's.
    assert main(["run", "--start-from", str(parent), "-o", str(tmp_path / "cli"), "--set",
                 "run.steps=1000", "--quiet"]) == 0  # fmt: skip
    assert_same_final_state(whole, tmp_path / "cli")
    assert "with its contact law, slope and time step" in capsys.readouterr().err
    assert main(["run", "--start-from", str(parent), "-o", str(tmp_path / "cli2"), "--set",
                 "contact.A=0.1", "--set", "run.steps=0", "--quiet"]) == 0  # fmt: skip
    assert "with contact.A = 0.1 (there 0.0)" in capsys.readouterr().err
    assert main(["config", "--start-from", str(parent), "--set", "contact.A=0.1"]) == 0
    shown = tomllib.loads(capsys.readouterr().out)
    assert shown["contact"]["A"] == 0.1 and shown["geometry"]["Lx"] == 5.0
    assert shown["run"]["start_from"] == str(parent.resolve())
    # The same from Python: the parent's configuration less its own start_from and machine.
    cfg = continuation(parent, {"contact.A": 0.1})
    assert cfg.contact.A == 0.1 and cfg.run.start_from == str(parent.resolve())
    assert cfg.geometry == load(parent / "config.toml").geometry
    with pytest.raises(ConfigError, match="no run configuration there"):
        continuation(tmp_path / "nothing")
    # A preset or a file is what the run is: the quick preset's 10 x 10 x 24 d is refused.
    assert main(["run", "--preset", "quick", "--start-from", str(parent), "-o",
                 str(tmp_path / "cli3"), "--quiet"]) == 2  # fmt: skip
    assert "its geometry" in capsys.readouterr().err and not (tmp_path / "cli3").exists()
    # Another A and theta: the grains, velocities and histories as the parent left them. The
    # child's law is its own configuration's, not the parent's: what differs is said and kept.
    other = tiny(contact={"A": 0.1}, run={"theta": 22.0, "steps": 0, "start_from": str(parent)})
    ramp = run_job(other, tmp_path / "ramp", progress=False, analyze=False)
    said = capsys.readouterr().err
    assert "contact.A = 0.1 (there 0.0), run.theta = 22.0 (there 24.0)" in said, said
    assert json.loads((ramp / "setup.json").read_text())["changed_from_parent"] == {
        "contact.A": [0.0, 0.1], "run.theta": [24.0, 22.0]}
    p, pe = Simulation.load(parent / "final.npz")
    c, ce = Simulation.load(ramp / "checkpoint.npz")
    for name in ("positions", "velocities", "angular_velocities"):
        assert np.array_equal(getattr(p, name), getattr(c, name)), name
    assert c.contact.A == 0.1 and c.gravity[0] == pytest.approx(np.sin(np.radians(22.0)))
    assert not np.array_equal(p.forces, c.forces)  # the new law's forces
    assert int(ce["flow_start"]) == p.step
    # A continuation keeps the grains: another geometry is refused before any work.
    bad = tiny(geometry={"H": 5.0}, run={"start_from": str(parent)})
    with pytest.raises(ConfigError, match="geometry"):
        run_job(bad, tmp_path / "bad", progress=False)
    assert not (tmp_path / "bad").exists()
    with pytest.raises(ConfigError, match="no finished run"):
        run_job(tiny(run={"start_from": str(tmp_path / "nothing")}), tmp_path / "bad2",
                progress=False)  # fmt: skip


def test_a_replicated_bed_is_its_parent_tiled_and_moves_as_its_copies(tmp_path):
    # A settled bed at 20 deg: dense, its contacts open with histories.
    # (SPEC §4's skin rule: its rebuilds come within the 400 steps below, before round-off
    # parts the copies by more than 1e-9 d; the shear frame's come later.)
    parent = run_job(tiny(contact={"A": 0.05}, run={"steps": 2000, "theta": 20.0,
                                                    "settle_max_time": 8.0},
                          engine={"skin_frame": "fixed"}),
                     tmp_path / "parent", progress=False, analyze=False)  # fmt: skip
    p, _ = Simulation.load(parent / "final.npz")
    n, L = p.n, p.box[:2]
    g, pl = p.grains, p.pairs
    is_open = (pl.hist != 0).any(axis=1)
    row = np.repeat(np.arange(n), np.diff(pl.row_start))
    across = (np.rint((g.x[row, :2] - g.x[pl.nbr, :2]) / L) != 0).any(axis=1)
    open_pairs = int(is_open.sum())
    assert open_pairs > 100 and (is_open & across).sum() > 5  # some across the periodic faces
    r = p.replicate(2, 3)
    assert r.n == 6 * n and np.allclose(r.box[:2], (2 * L[0], 3 * L[1]))
    # Every copy feels its original's forces: each open contact (across the faces too) found
    # its partner in the right copy, with its history.
    assert int((r.pairs.hist != 0).any(axis=1).sum()) == 6 * open_pairs
    shift = np.array([[ix * L[0], iy * L[1], 0.0] for ix in range(2) for iy in range(3)])

    def copies(a):
        return a.reshape(6, n, 3)

    for name in ("forces", "torques", "velocities", "angular_velocities"):
        assert np.array_equal(copies(getattr(r, name)), np.broadcast_to(getattr(p, name),
                              (6, n, 3))), name  # fmt: skip
    # Without a kick the copies move as the original, to round-off, through rebuilds.
    before = p.n_rebuilds
    p.run(400)
    r.run(400)
    assert p.n_rebuilds > before
    dx = copies(r.positions) - p.positions[None] - shift[:, None]
    dx[..., :2] -= np.rint(dx[..., :2] / L) * L
    assert np.abs(dx).max() < 1e-9
    assert np.abs(copies(r.velocities) - p.velocities[None]).max() < 1e-8
    # A kick parts them: flowing grains only, of the rms asked for.
    k = p.replicate(2, 1, kick=1e-3, seed=5)
    dv = k.velocities.reshape(2, n, 3) - p.velocities[None]
    assert np.all(dv[:, p.frozen] == 0.0)
    assert np.std(dv[:, ~p.frozen]) == pytest.approx(1e-3, rel=0.1)
    with pytest.raises(ConfigError, match="replicate"):
        p.replicate(0, 2)


def test_a_run_may_start_from_its_parent_tiled(tmp_path):
    parent = run_job(tiny(run={"steps": 1000}), tmp_path / "parent", progress=False,
                     analyze=False)  # fmt: skip
    wide = tiny(geometry={"Lx": 10.0, "Ly": 5.0},
                run={"steps": 0, "start_from": str(parent), "replicate": (2, 1)})
    child = run_job(wide, tmp_path / "child", progress=False, analyze=False)
    info = json.loads((child / "setup.json").read_text())
    pinfo = json.loads((parent / "setup.json").read_text())
    assert info["replicate"] == [2, 1]
    assert info["n_flowing"] == 2 * pinfo["n_flowing"] and info["n_base"] == 2 * pinfo["n_base"]
    # It starts from the parent's final state, twice, kicked by run.replicate_kick.
    p, _ = Simulation.load(parent / "final.npz")
    c, _ = Simulation.load(child / "final.npz")
    assert c.step == p.step and c.n == 2 * p.n
    dx = c.positions.reshape(2, p.n, 3) - p.positions[None]
    dx[1, :, 0] -= 5.0
    dx[..., :2] -= np.rint(dx[..., :2] / 5.0) * 5.0
    assert np.abs(dx).max() < 1e-12
    dv = c.velocities.reshape(2, p.n, 3) - p.velocities[None]
    assert 0 < np.abs(dv).max() < 1e-5  # the default kick, 1e-6 rms
    # And runs on: the series goes on from the parent's clock.
    more = tiny(geometry={"Lx": 10.0, "Ly": 5.0},
                run={"steps": 500, "start_from": str(parent), "replicate": (2, 1)})
    th = read_thermo(run_job(more, tmp_path / "more", progress=False, analyze=False)
                     / "thermo.csv")  # fmt: skip
    assert th["time"][-1] == pytest.approx(p.time + 500 * p.dt)
    # On the command line the geometry follows from the parent's.
    assert main(["run", str(parent / "config.toml"), "--start-from", str(parent),
                 "--replicate", "1", "2", "-o", str(tmp_path / "cli"), "--set", "run.steps=0",
                 "--threads", "1", "--quiet"]) == 0
    cli = json.loads((tmp_path / "cli" / "setup.json").read_text())
    assert cli["replicate"] == [1, 2] and cli["n_flowing"] == 2 * pinfo["n_flowing"]
    # Continued from the tiled run with its own configuration, the bed is not tiled again, and
    # the machine is this run's (the parent's --threads 1 is not kept).
    assert main(["run", "--start-from", str(tmp_path / "cli"), "-o", str(tmp_path / "cli2"),
                 "--set", "run.steps=0", "--quiet"]) == 0  # fmt: skip
    cfg2 = load(tmp_path / "cli2" / "config.toml")
    assert cfg2.run.replicate == (1, 1) and cfg2.engine.threads == 0
    assert cfg2.geometry == load(tmp_path / "cli" / "config.toml").geometry
    again = json.loads((tmp_path / "cli2" / "setup.json").read_text())
    assert again["n_flowing"] == cli["n_flowing"]
    # The geometry must be the parent's tiled; replicate needs a parent.
    with pytest.raises(ConfigError, match="tiled 2 x 1"):
        run_job(tiny(run={"start_from": str(parent), "replicate": (2, 1)}), tmp_path / "bad",
                progress=False)  # fmt: skip
    with pytest.raises(ConfigError, match="needs run.start_from"):
        run_job(tiny(run={"replicate": (2, 1)}), tmp_path / "bad3", progress=False)
    assert not (tmp_path / "bad3").exists()
    with pytest.raises(ConfigError, match="allowed 1 to 64"):
        tiny(run={"start_from": str(parent), "replicate": (0, 1)})
