"""Claim (ii) at fixed A: the plug thickness w against the bed's depth.

The paper finds w independent of H (100-300 d, a dense plug), eq. 11 too. The laptop report
tested it on three beds at A = 0.05 (18-30 d), by a chi^2 about one mean: with errors of
1-2 d that passes whatever w does. Here the beds are grouped by (theta, A) and the test is a
slope: w = w_0 + s x depth, fitted by weighted least squares to the beds' means (seeds
averaged), with the depth the measured free surface, and judged as claim (ii) of the paper
report judges it (``paper.claims.depth_slope``): w independent of depth is s = 0; the
alternative is a plug that scales with the flow, s = w / depth at the shallowest bed. Two
measures of w, from every run's own analysis (``analysis/summary.json``):

- ``plug_thickness``: the shear rate under a tenth of its peak (or the phi step where one is
  resolved; none is at these sizes), the report's w;
- ``yield_depth``: how far below the surface the modified Bagnold law's yield point lies, from
  its fit to the whole velocity profile.

    python reports/laptop/plug_depth.py RUN_DIR... -o reports/laptop

writes ``plug_depth.csv`` (one row per bed) and ``plug_depth.png`` and prints the README's
tables. How steady each run was is in the table: its regime and its approach fit's state.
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

from chuteflow.files import write_csv  # noqa: E402
from chuteflow.paper.claims import depth_slope  # noqa: E402
from chuteflow.paper.members import mean_over_seeds, yield_depth  # noqa: E402

MEASURES = (("plug_thickness", "w, shear rate under 10 % of its peak"),
            ("yield_depth", "modified Bagnold yield point, below the surface"))


def run_row(run: Path) -> dict:
    """One run's configuration, steadiness and both plug measures [d]."""
    cfg = tomllib.loads((run / "config.toml").read_text())
    s = json.loads((run / "analysis" / "summary.json").read_text())
    depth, depth_err = yield_depth(s)
    return {"run": run.name, "theta": float(cfg["run"]["theta"]),
            "A": float(cfg["contact"]["A"]), "H": float(cfg["geometry"]["H"]),
            "regime": s["regime"], "approach": (s.get("approach") or {}).get("state"),
            "depth": float(s["surface_height"]), "plug_thickness": float(s["plug_thickness"]),
            "plug_thickness_err": float(s["plug_thickness_err"]),
            "yield_depth": depth, "yield_depth_err": depth_err,
            "eq11": float(s["plug_thickness_eq11"])}


def beds(rows: list[dict]) -> list[dict]:
    """The runs of one (theta, A, H), seeds averaged (``paper.members.mean_over_seeds``: the
    standard error between them, at least their mean own error over sqrt(n))."""
    by: dict[tuple, list[dict]] = {}
    for r in rows:
        by.setdefault((r["theta"], r["A"], r["H"]), []).append(r)
    out = []
    for (theta, A, H), rs in sorted(by.items()):
        bed = {"theta": theta, "A": A, "H": H, "n": len(rs),
               "runs": " ".join(r["run"] for r in rs),
               "depth": float(np.mean([r["depth"] for r in rs])), "eq11": rs[0]["eq11"],
               "regimes": " ".join(sorted({r["regime"] for r in rs})),
               "approach": " ".join(sorted({str(r["approach"]) for r in rs}))}
        for key, _ in MEASURES:
            x = [r[key] for r in rs]
            bed[key], bed[f"{key}_err"], _ = mean_over_seeds(x, [r[f"{key}_err"] for r in rs])
            bed[f"{key}_sd"] = float(np.std(x, ddof=1)) if len(rs) > 1 else math.nan
        out.append(bed)
    return out


def figure(pts: list[dict], fits: dict, path: Path) -> None:
    """Both plug measures against the depth, one colour per (theta, A), with eq. 11 beside."""
    series = sorted({(p["theta"], p["A"]) for p in pts})
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, (key, label) in zip(axes, MEASURES, strict=True):
        for k, (theta, A) in enumerate(series):
            sel = [p for p in pts if (p["theta"], p["A"]) == (theta, A)]
            colour = f"C{k}"
            d = np.array([p["depth"] for p in sel])
            ax.errorbar(d, [p[key] for p in sel], [p[f"{key}_err"] for p in sel], fmt="o",
                        color=colour, capsize=3, label=f"{theta:g} deg, A = {A:g}")
            f = fits.get((theta, A, key))
            if f:
                xs = np.linspace(0.0, d.max() * 1.05, 2)
                ax.plot(xs, f["intercept"] + f["slope"] * xs, color=colour, lw=1)
                ax.plot(xs, f["scaling_slope"] * xs, color=colour, lw=0.8, ls=":")
        ax.set_xlim(0, None)
        ax.set_ylim(0, None)
        ax.set_xlabel("depth: the free surface above the base [d]")
        ax.set_title(label, fontsize=9)
    axes[0].set_ylabel("plug thickness [d]")
    axes[0].legend(fontsize=8, title="solid: fitted line; dotted: w proportional to depth",
                   title_fontsize=7)
    eq11 = ", ".join(f"{t:g} deg, A = {a:g}: {p['eq11']:.1f} d" for (t, a), p in
                     {(p["theta"], p["A"]): p for p in pts}.items())  # fmt: skip
    fig.suptitle(f"eq. 11: {eq11}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("-o", "--output", default=".")
    args = ap.parse_args()
    rows = [run_row(Path(r)) for r in args.runs]
    pts = beds(rows)
    fits = {}
    for theta, A in sorted({(p["theta"], p["A"]) for p in pts}):
        sel = [p for p in pts if (p["theta"], p["A"]) == (theta, A)]
        if len(sel) < 2:
            continue
        for key, _ in MEASURES:
            f = fits[(theta, A, key)] = depth_slope([p["depth"] for p in sel],
                                                    [p[key] for p in sel],
                                                    [p[f"{key}_err"] for p in sel])
            for p in sel:
                p[f"{key}_slope"], p[f"{key}_slope_err"] = f["slope"], f["slope_err"]
                p[f"{key}_verdict"] = f["verdict"]
            print(f"{theta:g} deg, A = {A:g}, {key}: dw/d(depth) = {f['slope']:+.3f} +- "
                  f"{f['slope_err']:.3f} (chi2 {f['chi2']:.1f} for {f['dof']} dof; "
                  f"proportional: {f['scaling_slope']:.3f}): {f['verdict']}")
    out = Path(args.output)
    write_csv(out / "plug_depth.csv", rows=pts)
    figure(pts, fits, out / "plug_depth.png")
    print("| theta | A | H [d] | seeds | depth [d] | how steady | w [d] | yield depth [d] | "
          "eq. 11 [d] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for p in pts:
        sd = {k: f" (sd {p[f'{k}_sd']:.2f})" if p["n"] > 1 else "" for k, _ in MEASURES}
        print(f"| {p['theta']:g} | {p['A']:g} | {p['H']:g} | {p['n']} | {p['depth']:.1f} | "
              f"{p['regimes']}, approach {p['approach']} | {p['plug_thickness']:.2f} +- "
              f"{p['plug_thickness_err']:.2f}{sd['plug_thickness']} | {p['yield_depth']:.2f} "
              f"+- {p['yield_depth_err']:.2f}{sd['yield_depth']} | {p['eq11']:.1f} |")


if __name__ == "__main__":
    main()
