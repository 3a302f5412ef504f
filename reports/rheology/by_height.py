"""Where do a group of runs leave the dilatancy law? The residuals phi - phi_law and mu - mu_law
per 1 d above the base (``rheology.residuals_by_height``) and over bands of height, for the
fitted runs and for named groups of runs, read from a stored study's ``state_points.csv`` (so
no run is needed). Each band's value is the mean over the group's runs of each run's mean over
its bins in the band, with the error from the runs' scatter (as ``by_height``). Then the same
groups' points in the law (above its base layer) by bands of Coh, with their mean I and height:
do two groups differ where they sample the same (I, Coh)? (errors: the bins' scatter, which
takes a run's bins as independent.) Last, every run's mean residual over one band of height
(``--run-band``) beside its mean I and Coh there, and how the residual follows each across
the runs (correlation coefficients). ``--run DIR`` adds an analysed run, held out, against the
study's laws (its ``local_rheology.json``, beside the CSV), with no fit made again.

    python reports/rheology/by_height.py STATE_POINTS_CSV OUTDIR \
        [--group "NAME=run,run,..."] ... [--bands 1.5,3.5,6.5,40] [--coh-bands 0,0.3,...] \
        [--run-band 3.5,6.5] [--run RUN_DIR] ...

writes OUTDIR/by_height.txt (printed too), by_height.csv and by_height.png
(``bash reports/rheology/make.sh`` runs it on the base-layer fit).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from chuteflow.files import atomic_write_text, write_csv  # noqa: E402
from chuteflow.rheology import load_run, points_against, residuals_by_height  # noqa: E402

BH_COLUMNS = ("z", "runs", "phi_offset", "phi_offset_err", "mu_offset", "mu_offset_err",
              "I_offset", "I_offset_err")


def band_means(points: pd.DataFrame, runs: list[str], lo: float, hi: float
               ) -> tuple[float, float, float, float, int, int]:  # fmt: skip
    """(phi offset, its error, mu offset, its error, runs, bins) over ``runs``' bins with
    lo <= z < hi [d above the base]: the mean of each run's mean, errors from their scatter
    (NaN with fewer than two runs)."""
    p = points[points.run.isin(runs) & (points.z >= lo) & (points.z < hi)]
    per = p.assign(dphi=p.phi - p.phi_fit, dmu=p.mu - p.mu_fit).groupby("run")[["dphi", "dmu"]]
    m = per.mean()
    n = len(m)
    if n == 0:
        return (math.nan,) * 4 + (0, 0)  # type: ignore[return-value]

    def se(c: str) -> float:
        return float(m[c].std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan

    return float(m.dphi.mean()), se("dphi"), float(m.dmu.mean()), se("dmu"), n, len(p)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("points", type=Path, help="a state_points.csv of chuteflow rheology")
    ap.add_argument("outdir", type=Path)
    ap.add_argument("--group", action="append", default=[],
                    help='"NAME=run,run,...": runs (names in the file) grouped as NAME')
    ap.add_argument("--bands", default="1.5,3.5,6.5,40",
                    help="band edges [d above the base] (default: %(default)s)")
    ap.add_argument("--coh-bands", default="0,0.3,0.6,0.8,1,1.5,5",
                    help="band edges in Coh (default: %(default)s)")
    ap.add_argument("--run-band", default="3.5,6.5",
                    help="the band of height [d] of the per-run table (default: %(default)s)")
    ap.add_argument("--run", action="append", default=[], metavar="DIR",
                    help="an analysed run to add, held out, against the study's laws")
    a = ap.parse_args(argv)
    points = pd.read_csv(a.points)
    if a.run:
        study = json.loads((a.points.parent / "local_rheology.json").read_text())
        added = pd.DataFrame(points_against([load_run(d) for d in a.run], study))
        points = pd.concat([points, added], ignore_index=True)
    edges = [float(e) for e in a.bands.split(",")]
    coh_edges = [float(e) for e in a.coh_bands.split(",")]
    groups = {"fitted runs": sorted(set(points.run[points.fitted == 1]))}
    for g in a.group:
        name, _, names = g.rpartition("=")
        runs = [r for r in names.split(",") if r]
        unknown = sorted(set(runs) - set(points.run))
        if not name or not runs or unknown:
            ap.error(f"--group {g!r}: give NAME=run,run,... with runs of {a.points} "
                     f"(unknown: {', '.join(unknown) or 'none'})")
        groups[name] = runs
    cols = points.to_dict("list")
    lines, rows = [f"residuals about the laws of {a.points.parent.name}/{a.points.name} "
                   "(phi - phi_law, mu - mu_law)"], []
    fig, ax = plt.subplots(1, 2, figsize=(9, 4), sharey=True)
    for name, runs in groups.items():
        bh = residuals_by_height(cols, runs)
        rows += [{"group": name, **{c: bh[c][k] for c in BH_COLUMNS}}
                 for k in range(len(bh["z"]))]
        for i, key in enumerate(("phi", "mu")):
            ax[i].errorbar(bh[f"{key}_offset"], bh["z"], xerr=bh[f"{key}_offset_err"],
                           marker="o", ms=3, capsize=2, label=f"{name} ({len(runs)})")  # fmt: skip
        lines.append(f"{name} ({len(runs)} runs: {', '.join(runs)}):")
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            dphi, ephi, dmu, emu, n, nb = band_means(points, runs, lo, hi)
            lines.append(f"  {lo:g}-{hi:g} d above the base ({n} runs, {nb} bins): "
                         f"phi {dphi:+.4f} +- {ephi:.4f}, mu {dmu:+.4f} +- {emu:.4f}")
        for lo, hi in zip(coh_edges[:-1], coh_edges[1:], strict=True):
            p = points[points.run.isin(runs) & (points.in_law == 1) & (points.coh >= lo)
                       & (points.coh < hi)]  # fmt: skip
            if len(p) > 1:
                r = p.phi - p.phi_fit
                lines.append(f"  Coh {lo:g}-{hi:g} ({len(p)} bins in the law, I {p.I.mean():.3f}, "
                             f"z {p.z.mean():.1f} d): phi {r.mean():+.4f} +- {r.sem():.4f}")
    lo, hi = (float(e) for e in a.run_band.split(","))
    band = points[(points.z >= lo) & (points.z < hi)]
    per = band.assign(dphi=band.phi - band.phi_fit).groupby("run").agg(
        dphi=("dphi", "mean"), I=("I", "mean"), coh=("coh", "mean"),
        fitted=("fitted", "first")).sort_values("coh")  # fmt: skip
    lines.append(f"each run {lo:g}-{hi:g} d above the base, by Coh there (phi - phi_law, I, Coh):")
    lines += [f"  {run}{'' if q.fitted else ' (held out)'}: {q.dphi:+.4f}, I {q.I:.3f}, "
              f"Coh {q.coh:.3f}" for run, q in per.iterrows()]
    if len(per) > 2 and per.dphi.std() > 0:
        lines.append(f"  correlation of phi - phi_law with Coh {per.dphi.corr(per.coh):+.2f}, "
                     f"with I {per.dphi.corr(per.I):+.2f} ({len(per)} runs)")
    left_out = points.z[points.in_law == 0]
    for i, key in enumerate(("phi - phi_law", "mu - mu_law")):
        ax[i].axvline(0, color="0.6", lw=0.8)
        if len(left_out):  # the base layer the laws were fitted without
            ax[i].axhspan(0, points.z[points.in_law == 1].min() - 0.5, color="0.9", zorder=0)
        ax[i].set_xlabel(key)
    ax[0].set_ylim(bottom=points.z.min() - 0.7)
    ax[0].set_ylabel("z above the base [d]")
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    a.outdir.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.outdir / "by_height.png", dpi=130)
    write_csv(a.outdir / "by_height.csv", rows=rows, names=["group", *BH_COLUMNS],
              comment="residuals about the laws per 1 d above the base, by group of runs")
    text = "\n".join(lines) + "\n"
    atomic_write_text(a.outdir / "by_height.txt", text)
    print(text, end="")


if __name__ == "__main__":
    main()
