"""The trend rule's window against the approach rule's, in the same run.

Each member of ``sweeps/laptop-levelled.toml`` ran with ``run.steady_rule = "approach"``. The
judges do not touch the dynamics, so up to the step at which the trend rule would have said
steady the run *is* the trend-rule run. This replays the trend rule on the member's KE series
(``analysis.judge_as_it_runs``), analyses that window (``analyze_run`` with the window: the
50 tau judged and the lifetime_time after it) and sets its numbers beside those of the window
the run stopped on (levelled, or the last before max_time), both analysed with the code of
now (the final window's into the member's own ``analysis``)::

    python reports/laptop/levelled.py runs/laptop-levelled -o reports/laptop

writes ``levelled.csv`` (one row per member and rule) and ``levelled.png`` (each KE with both
windows), and prints the table of ``reports/laptop/README.md``. ``shortfall`` is
1 - KE(trend window) / KE(final window), with the standard errors of the two means from 5 tau
blocks, their AR(1) factor included.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib
import numpy as np
import tomllib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from chuteflow.analysis import (  # noqa: E402
    ApproachFit,
    block_means,
    judge_as_it_runs,
    mean_with_error,
)
from chuteflow.analyze import analyze_run  # noqa: E402
from chuteflow.config import from_dict  # noqa: E402
from chuteflow.files import write_csv  # noqa: E402
from chuteflow.io import read_thermo  # noqa: E402
from chuteflow.results import lookup  # noqa: E402

COLUMNS = ("approach.state", "approach.gap", "approach.gap_err", "approach.relaxation_time",
           "regime", "plug_thickness", "plug_thickness_err", "plug_thickness_eq11",
           "bagnold.rms_residual", "modified_bagnold.rms_residual", "modified_bagnold.h",
           "modified_bagnold.h_err", "modified_bagnold.h_from", "modified_bagnold.kappa",
           "modified_bagnold.kappa_err", "modified_bagnold.beta", "modified_bagnold.beta_err",
           "stress_fit.kappa", "stress_fit.kappa_err", "omega.h/4", "omega.h/2",
           "omega.3h/4", "omega_err.h/4", "omega_err.h/2", "omega_err.3h/4",
           "omega_lower.h/4", "omega_lower.h/2", "omega_lower.3h/4", "mu_I_fit.mu_0",
           "phi_I.phi_0", "contact_lifetimes.fraction_longer_than_0.3tau")  # fmt: skip
BLOCK = 5.0  # tau, as the approach fit's blocks


def window_mean(t: np.ndarray, ke: np.ndarray, t0: float, t1: float) -> tuple[float, float]:
    """Mean KE over (t0, t1] and its standard error from 5 tau blocks (AR(1)-corrected)."""
    sel = (t > t0) & (t <= t1 + 1e-9)
    return mean_with_error(t[sel], ke[sel], BLOCK)


def member(d: Path) -> tuple[list[dict], dict]:
    cfg = from_dict(tomllib.loads((d / "config.toml").read_text()))
    halt = json.loads((d / "halt.json").read_text())
    th = read_thermo(d / "thermo.csv")
    flow = th["phase"] == "flow"
    t_tilt = halt["window"][1] - halt["flow_time"]
    t, ke, vx = th["time"][flow] - t_tilt, th["ke_per_grain"][flow], th["vx_mean"][flow]
    avg, tol = cfg.run.average_time, cfg.run.steady_tol
    rows, plot = [], {"name": d.name, "t": t, "ke": ke, "windows": {}}
    verdict, t_trend = judge_as_it_runs(t, ke, vx, avg, tol, "trend")
    if verdict is None or verdict.regime != "steady":
        t_trend = None
    lev = analyze_run(d)  # its halt.json's window
    lw = [w - t_tilt for w in lev["steady_window"]]
    ke_lev, ke_lev_err = window_mean(t, ke, *lw)  # the final window's
    windows = [("approach", lw, lev, halt["regime"])]
    if t_trend is not None:
        tw = [max(t_trend - avg, 0.0), t_trend + cfg.output.lifetime_time]
        s = analyze_run(d, d / "analysis-trend", window=(tw[0] + t_tilt, tw[1] + t_tilt))
        seen = t <= t_trend + 1e-9  # the approach fit as the trend-rule run would have made it
        fit = ApproachFit(tol=tol).compute(t[seen], ke[seen], (tw[0], t_trend))
        s["approach"] = fit.to_dict()
        s.pop("contact_lifetimes", None)  # sampled after the levelled window only
        windows.insert(0, ("trend", tw, s, "steady"))
    for rule, w, s, regime in windows:
        m, err = window_mean(t, ke, *w)
        row = {"member": d.name, "rule": rule, "t_stop": round(w[1], 2),
               "window_from": round(w[0], 2), "ke_per_grain": m, "ke_err": err,
               "shortfall": None, "shortfall_err": None}
        if rule == "trend":
            short = 1.0 - m / ke_lev
            row["shortfall"] = short
            row["shortfall_err"] = math.hypot(err / ke_lev, m * ke_lev_err / ke_lev**2)
        for k in COLUMNS:
            v = lookup(s, k)
            row[k] = None if isinstance(v, (dict, list)) else v
        row["regime"] = regime  # the run's verdict on that window, not the summary's trend
        rows.append(row)
        plot["windows"][rule] = (w, m, lookup(s, "approach.ke_inf"))
    return rows, plot


def figure(plots: list[dict], path: Path) -> None:
    n = len(plots)
    fig, axes = plt.subplots(n, 1, figsize=(7, 2.2 * n), squeeze=False, sharex=True)
    colours = {"trend": "tab:orange", "approach": "tab:green"}
    for ax, p in zip(axes[:, 0], plots, strict=True):
        c, means = block_means(p["t"], p["ke"], BLOCK)
        ax.plot(p["t"], p["ke"], lw=0.4, color="0.7")
        ax.plot(c, means, lw=1.2, color="k", label="5 tau means")
        for rule, (w, m, ke_inf) in p["windows"].items():
            ax.axvspan(*w, color=colours[rule], alpha=0.25, label=f"{rule} rule's window")
            ax.hlines(m, *w, color=colours[rule], lw=2)
            if ke_inf is not None:
                ax.axhline(ke_inf, color=colours[rule], ls=":", lw=1)
        ax.set_title(p["name"], fontsize=9)
        ax.set_ylabel("KE per grain [m g d]")
    axes[0, 0].legend(fontsize=7, loc="lower right")
    axes[-1, 0].set_xlabel("time since the tilt [tau]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sweep_dir")
    ap.add_argument("-o", "--output", default=".")
    args = ap.parse_args()
    rows, plots = [], []
    for d in sorted((Path(args.sweep_dir) / "members").iterdir()):
        if (d / "halt.json").exists() and (d / "analysis" / "summary.json").exists():
            r, p = member(d)
            rows += r
            plots.append(p)
    out = Path(args.output)
    write_csv(out / "levelled.csv", rows=rows)
    figure(plots, out / "levelled.png")
    print("| member | rule | window [tau] | KE per grain | below the final window [%] | "
          "approach fit: state, gap [%] | w [d] | h [d] | kappa: velocity, stress | "
          "Omega h/4, h/2, 3h/4 |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        short = r["shortfall"]
        below = "" if short is None else f"{100 * short:+.1f} +- {100 * r['shortfall_err']:.1f}"
        gap = r["approach.gap"]
        mb = "modified_bagnold."
        om = ", ".join(f"{r[f'omega.{h}']:.2f} +- {r[f'omega_err.{h}']:.2f}"
                       for h in ("h/4", "h/2", "3h/4"))
        if r[mb + "kappa"] < 2 * r[mb + "kappa_err"]:  # Omega = beta / (kappa gdot) unbounded
            om = "kappa within 2 sigma of 0: > " + ", ".join(
                "-" if (b := r[f"omega_lower.{h}"]) is None else f"{b:.3g}"
                for h in ("h/4", "h/2", "3h/4"))  # fmt: skip
        flow = f"{r[mb + 'h']:.1f} +- {r[mb + 'h_err']:.1f} ({r[mb + 'h_from']})"
        kap = (f"{r[mb + 'kappa']:.3g} +- {r[mb + 'kappa_err']:.2g}, "
               f"{r['stress_fit.kappa']:.3g} +- {r['stress_fit.kappa_err']:.2g}")
        gap = "-" if gap is None else f"{100 * gap:+.1f} +- {100 * r['approach.gap_err']:.1f}"
        print(f"| {r['member']} | {r['rule']} | {r['window_from']:.0f}-{r['t_stop']:.0f} | "
              f"{r['ke_per_grain']:.2f} +- {r['ke_err']:.2f} | {below} | {r['approach.state']}, "
              f"{gap} | {r['plug_thickness']:.1f} +- {r['plug_thickness_err']:.1f} | {flow} | "
              f"{kap} | {om} |")

if __name__ == "__main__":
    main()
