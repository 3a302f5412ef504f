"""Does a realisation keep a KE level of its own? Runs that stopped steady, each continued at
fixed length from its final state (``RUN-long`` beside ``RUN``: ``chuteflow run --start-from
RUN --set run.until='"steps"'``, as ``make.sh RUNS persistence`` makes them).

Seeds of one state point hold KE levels further apart than their windows' quoted errors
(``chuteflow replicates``). Either each realisation has a level of its own (its base, a
lasting structure of its packing), which its continuation keeps, or the KE wanders on scales
longer than a window and each window caught it somewhere: then the continuations' means lie
as close together as their wander allows. The continuations are read, not the windows: the
trend rule chose each window as a flat stretch, the continuations are not chosen.

- the wander: the KE's integrated autocorrelation time T_int over the continuations (1 tau
  means, each run about its own mean, pooled: :func:`chuteflow.analysis.integrated_time`)
  and its sd, hence the error of a window-length mean, sd sqrt(T_int / T), beside the errors
  the windows quote and the scatter of the seeds' window means;
- each run's window mean against its continuation's: a KE still rising after the trend
  rule's stop shows as continuations above their windows;
- the continuations' means against one another: chi^2 with their errors from T_int, the
  scatter beyond them (Paule and Mandel), and the correlation of the window means with the
  continuations' across runs (a level of its own keeps a high run high).

Writes ``persistence.csv`` (a row per run), ``acf.csv`` (the pooled autocorrelation) and
``persistence.png`` (the series with their windows and the continuations' means; the
autocorrelation).

Usage: python reports/replicates/persistence.py RUN [RUN ...] [-o OUT] [--suffix -long]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np
import tomllib
from scipy import stats

from chuteflow.analysis import autocorrelation, block_means, integrated_time
from chuteflow.io import read_thermo
from chuteflow.replicates import cochran_q, error_ratio, realisation_sd

#: The series is cut into means over this many tau before its autocorrelation is measured.
SAMPLE = 1.0


def flow_series(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """The flow phase's (time [tau], KE per grain [m g d]) of a run's ``thermo.csv``."""
    th = read_thermo(run / "thermo.csv")
    flow = th["phase"] == "flow"
    return th["time"][flow], th["ke_per_grain"][flow]


def load(run: Path, suffix: str) -> dict:
    """A parent run that stopped steady and its continuation: their series and the window."""
    cont = run.parent / (run.name + suffix)
    for d, f in ((run, "analysis/summary.json"), (cont, "thermo.csv"), (cont, "config.toml")):
        if not (d / f).exists():
            raise SystemExit(f"persistence: {d / f} is missing")
    summary = json.loads((run / "analysis/summary.json").read_text())
    if summary.get("regime") != "steady":
        raise SystemExit(f"persistence: {run} is {summary.get('regime')}, not steady")
    parent = tomllib.loads((cont / "config.toml").read_text())["run"].get("start_from")
    if parent is None or Path(parent).resolve() != run.resolve():
        raise SystemExit(f"persistence: {cont} does not continue {run} (start_from {parent})")
    t0, e0 = flow_series(run)
    t1, e1 = flow_series(cont)
    after = t1 > t0[-1]
    rule = summary["regime_rule"]
    w = [float(x) for x in summary["steady_window"]]
    return {"name": run.name, "window": w, "ke_window": float(rule["ke_per_grain"]),
            "ke_window_err": float(rule["ke_per_grain_err"]), "t_cont": float(t1[0]),
            "time": np.concatenate([t0, t1[after]]), "ke": np.concatenate([e0, e1[after]])}


def measure(runs: list[dict]) -> dict:
    """The wander, each run's means and the test between runs (see the module's docstring)."""
    spans = []
    for r in runs:
        t, e = r["time"], r["ke"]
        cont = t > r["t_cont"] - 1e-9
        _, b = block_means(t[cont], e[cont], SAMPLE)
        spans.append(b)
        r.update(ke_cont=float(e[cont].mean()), cont_time=float(t[-1] - r["t_cont"]),
                 sd=float(np.std(b, ddof=1)))
    t_int, lag = integrated_time(spans, SAMPLE)
    t_raw, _ = integrated_time(spans, SAMPLE, corrected=False)
    window = float(np.median([r["window"][1] - r["window"][0] for r in runs]))
    sd = float(np.sqrt(np.mean([r["sd"] ** 2 for r in runs])))
    for r in runs:
        r["ke_cont_err"] = r["sd"] * math.sqrt(t_int / r["cont_time"])
        r["ke_window_err_wander"] = r["sd"] * math.sqrt(t_int / window)
        r["cont_minus_window"] = r["ke_cont"] - r["ke_window"]
        r["cont_minus_window_err"] = math.hypot(r["ke_cont_err"], r["ke_window_err_wander"])
        r["cont_minus_window_sigma"] = r["cont_minus_window"] / r["cont_minus_window_err"]
    y = np.array([r["ke_cont"] for r in runs])
    ey = np.array([r["ke_cont_err"] for r in runs])
    chi2 = cochran_q(y, ey)
    wm = np.array([r["ke_window"] for r in runs])
    rel = (y - wm) / wm
    rel_err = np.array([r["cont_minus_window_err"] for r in runs]) / wm
    # The plain sum, a lower bound: with it the runs' errors are smaller and chi^2 larger.
    chi2_raw = chi2 * t_int / t_raw
    # A check of T_int itself: each run's window against its continuation, in sigmas, has an
    # rms of 1 where the errors from T_int are right.
    z = np.array([r["cont_minus_window_sigma"] for r in runs])
    out = {"t_int": t_int, "t_int_raw": t_raw, "t_int_lag": lag * SAMPLE,
           "p_raw": error_ratio(chi2_raw, len(runs) - 1)["p"], "sd": sd, "window": window,
           "z_rms": float(np.sqrt(np.mean(z**2))),
           "z_rms_raw": float(np.sqrt(np.mean(z**2) * t_int / t_raw)),
           "window_err_wander": sd * math.sqrt(t_int / window),
           "window_err_quoted": float(np.median([r["ke_window_err"] for r in runs])),
           "window_sd_between": float(np.std(wm, ddof=1)),
           "cont_sd_between": float(np.std(y, ddof=1)), "cont_err": float(np.median(ey)),
           "chi2": chi2, "dof": len(runs) - 1, "between": error_ratio(chi2, len(runs) - 1),
           "beyond": realisation_sd(y, ey), "rise": float(rel.mean()),
           "rise_err": float(np.sqrt((rel_err**2).sum()) / rel.size),
           "r_window_cont": float(stats.pearsonr(wm, y).statistic) if len(runs) > 2
           else math.nan}  # fmt: skip
    # The autocorrelation that T_int sums, for the figure and acf.csv, to half the shortest.
    out["acf"] = autocorrelation(spans)[: min(b.size for b in spans) // 2]
    return out


def report(runs: list[dict], m: dict) -> str:
    """The findings in words and numbers."""
    lines = [f"{len(runs)} runs, each continued {min(r['cont_time'] for r in runs):.0f}-"
             f"{max(r['cont_time'] for r in runs):.0f} tau after its window",
             f"wander: sd of {SAMPLE:g} tau means {m['sd']:.3g} m g d per grain, T_int "
             f"{m['t_int']:.1f} tau (window {m['t_int_lag']:.0f} tau; the plain sum, biased "
             f"low, {m['t_int_raw']:.1f}: the correction x{m['t_int'] / m['t_int_raw']:.1f}, "
             "uncertain where large)",
             f"a {m['window']:.0f} tau window's mean: error {m['window_err_wander']:.3g} from "
             f"the wander; the windows quote {m['window_err_quoted']:.3g} (median); the seeds' "
             f"window means scatter by {m['window_sd_between']:.3g}",
             "", "run | window KE (quoted; from the wander) | continuation KE | cont - window "
                 "[sigma]"]  # fmt: skip
    for r in runs:
        lines.append(f"{r['name']} | {r['ke_window']:.3f} +- {r['ke_window_err']:.3f} "
                     f"({r['ke_window_err_wander']:.3f}) | "
                     f"{r['ke_cont']:.3f} +- {r['ke_cont_err']:.3f} | "
                     f"{r['cont_minus_window']:+.3f} ({r['cont_minus_window_sigma']:+.1f})")
    b, s = m["between"], m["beyond"]
    lines += ["", f"continuation over window: {100 * m['rise']:+.1f} +- "
                  f"{100 * m['rise_err']:.1f} % (mean over runs); rms of cont - window "
                  f"{m['z_rms']:.2f} sigma (1 if T_int is right; {m['z_rms_raw']:.2f} with the "
                  "plain sum's)",
              f"continuations' means: sd {m['cont_sd_between']:.3g} between runs, errors "
              f"{m['cont_err']:.3g} (median); chi^2 {m['chi2']:.2f} on {m['dof']} dof, p = "
              f"{b['p']:.3g} (with the plain sum's T_int {m['p_raw']:.3g}); scatter beyond "
              f"the wander {s[0]:.3g} (68 %: {s[1]:.3g}-{s[2]:.3g})",
              f"correlation of window and continuation means across runs: "
              f"r = {m['r_window_cont']:.2f}",
              "verdict: " + ("the continuations' means differ beyond their wander: each "
                             "realisation keeps a level of its own" if b["p"] < 0.05 else
                             "the continuations' means agree within their wander: the seeds' "
                             "scatter is the wander, which a longer average removes")]
    return "\n".join(lines)


def write(runs: list[dict], m: dict, out: Path) -> None:
    """persistence.csv, acf.csv and persistence.png in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    keys = ("name", "ke_window", "ke_window_err", "ke_window_err_wander", "ke_cont",
            "ke_cont_err", "cont_time", "cont_minus_window", "cont_minus_window_sigma",
            "sd")  # fmt: skip
    with open(out / "persistence.csv", "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow([*keys, "window_t0", "window_t1", "t_int"])
        for r in runs:
            wr.writerow([r[k] for k in keys] + [*r["window"], m["t_int"]])
    with open(out / "acf.csv", "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["lag", "acf"])
        for k, a in enumerate(m["acf"]):
            wr.writerow([k * SAMPLE, a])
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [2.2, 1]})
    for r, c in zip(runs, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False):
        tb, eb = block_means(r["time"], r["ke"], 5.0)
        ax.plot(tb, eb, color=c, lw=1, label=r["name"])
        ax.axvspan(*r["window"], color=c, alpha=0.08)
        ax.hlines(r["ke_cont"], r["t_cont"], r["time"][-1], color=c, ls="--", lw=1)
    ax.set_xlabel("time [tau]")
    ax.set_ylabel("KE per grain [m g d] (5 tau means)")
    ax.set_title("windows shaded; continuations' means dashed", fontsize=9)
    ax.legend(fontsize=7)
    lag = np.arange(m["acf"].size) * SAMPLE
    bx.plot(lag, m["acf"], color="k", lw=1)
    bx.axhline(0, color="0.6", lw=0.8)
    bx.axvline(m["t_int"], color="C3", ls=":", label=f"T_int = {m['t_int']:.0f} tau")
    bx.set_xlabel("lag [tau]")
    bx.set_ylabel("autocorrelation of the KE")
    bx.legend(fontsize=8)
    fig.tight_layout()
    for ext in ("png", "pdf"):
        fig.savefig(out / f"persistence.{ext}", dpi=130)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("-o", "--out", type=Path, default=Path("persistence"))
    ap.add_argument("--suffix", default="-long", help="the continuation's name after its run's")
    a = ap.parse_args(argv)
    if len(a.runs) < 2:
        raise SystemExit("persistence: two or more runs needed")
    runs = [load(r, a.suffix) for r in a.runs]
    m = measure(runs)
    text = report(runs, m)
    write(runs, m, a.out)
    print(text)


if __name__ == "__main__":
    main()
