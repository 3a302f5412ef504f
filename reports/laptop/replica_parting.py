"""How a tiled bed's copies part, and how its kinetic energy wanders per copy and as a whole.

A run started with ``chuteflow run --replicate NX NY`` begins as NX x NY identical copies of its
parent (``run.replicate_kick`` apart). Until they part, the wider bed is the small one counted
several times; once they have, its KE averages the copies' wanders. From the run's snapshots
(``output.dump_every``; grain tag c N + i is copy c's grain i) this measures, against the time
since the tiling:

- ``corr``: the correlation of counterpart grains' velocity fluctuations (v minus the copy's own
  mean velocity profile, 1 d bins) between each copy and copy 0, averaged over the copies: 1
  for exact copies, ~0 once they have parted;
- each copy's KE per flowing grain and the whole bed's, and each copy's mean v_x in the top
  ``--top`` d (the plug);
- how the copies' KE and top-layer v_x series correlate with copy 0's after ``--skip``: ~1
  for a mode that spans the box (one plug riding on the whole bed), ~0 for copies that wander
  on their own.

Then, over the snapshots after ``--skip`` tau, how much the whole bed's KE wanders against a
single copy's (the standard deviation of means over ``--block`` tau): if the copies wander
independently, the whole wanders half as much as a copy in a 2 x 2 tiling. The same from the
whole bed's thermo series, and from its parent's (the small bed it was tiled from)::

    python reports/laptop/replica_parting.py runs/wide2x2/th25_A0.05_H24_s1 \\
        -o reports/laptop/wide/th25_A0.05

writes ``parting.csv`` and ``parting.png`` to ``-o`` and prints the summary.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from chuteflow.analysis import block_means  # noqa: E402
from chuteflow.config import load  # noqa: E402
from chuteflow.files import write_csv  # noqa: E402
from chuteflow.io import dump_files, read_dump, read_thermo  # noqa: E402


def fluctuations(z: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v minus its mean in 1 d bins of z (one copy's flowing grains)."""
    b = np.floor(z).astype(np.int64)
    b -= b.min()
    out = np.empty_like(v)
    count = np.bincount(b)
    for a in range(3):
        mean = np.bincount(b, v[:, a], minlength=count.size) / np.maximum(count, 1)
        out[:, a] = v[:, a] - mean[b]
    return out


def frame(path: Path, ncopy: int, top: float) -> dict[str, object]:
    """Per-copy KE per flowing grain and mean v_x of the grains within ``top`` d of the bed's
    top (the plug), and the copies' fluctuation correlation with copy 0."""
    d = read_dump(path)
    order = np.argsort(d["id"])
    flowing = (d["type"][order] == 1).reshape(ncopy, -1)[0]  # the same grains in every copy
    v = np.stack([d[k][order] for k in ("vx", "vy", "vz")], axis=1).reshape(ncopy, -1, 3)
    z = d["z"][order].reshape(ncopy, -1)
    v, z = v[:, flowing], z[:, flowing]
    ke = 0.5 * (v * v).sum(axis=2).mean(axis=1)
    surface = np.quantile(z, 0.99)  # one surface for all copies: the same slab in each
    vx_top = np.array([v[c, z[c] > surface - top, 0].mean() for c in range(ncopy)])
    dv = np.stack([fluctuations(z[c], v[c]) for c in range(ncopy)])
    corr = [float((dv[c] * dv[0]).sum() / np.sqrt((dv[c] ** 2).sum() * (dv[0] ** 2).sum()))
            for c in range(1, ncopy)]  # fmt: skip
    return {"step": int(d["step"]), "ke": ke, "vx_top": vx_top, "corr": float(np.mean(corr))}


def copy_correlation(y: np.ndarray, t: np.ndarray | None = None) -> float:
    """Mean Pearson correlation between copy 0's series and each other copy's (y: (T, ncopy)):
    ~1 where the copies move together (a mode spanning the box), ~0 where independently.
    With ``t``, of the series less each one's straight line (the fluctuations about a trend)."""
    if t is not None:
        y = y - np.stack([np.polyval(np.polyfit(t, y[:, c], 1), t) for c in range(y.shape[1])],
                         axis=1)  # fmt: skip
    return float(np.mean([np.corrcoef(y[:, 0], y[:, c])[0, 1] for c in range(1, y.shape[1])]))


def block_spread(t: np.ndarray, y: np.ndarray, block: float) -> float:
    """Standard deviation of the means of y over consecutive blocks of ``block`` tau, a last
    block under 80 % full left out."""
    _, means = block_means(t, y, block)
    if (t[-1] - t[0]) / block % 1.0 < 0.8 - 1e-9:
        means = means[:-1]
    return float(np.std(means, ddof=1)) if means.size > 2 else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", help="a run started with chuteflow run --replicate")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--skip", type=float, default=30.0, help="tau after the tiling left out "
                    "of the wander (default %(default)g)")
    ap.add_argument("--block", type=float, default=10.0, help="block of the wander [tau]")
    ap.add_argument("--top", type=float, default=3.0, help="the top layer's depth [d] "
                    "(default %(default)g, the plug's scale)")
    args = ap.parse_args()
    run = Path(args.run_dir)
    setup = json.loads((run / "setup.json").read_text())
    nx, ny = setup["replicate"]
    ncopy = nx * ny
    dt = load(run / "config.toml").run.dt
    frames = [frame(p, ncopy, args.top) for p in dump_files(run)]
    t0 = setup["start_time"]
    t = np.array([f["step"] * dt for f in frames]) - t0
    ke = np.array([f["ke"] for f in frames])
    corr = np.array([f["corr"] for f in frames])
    vx_top = np.array([f["vx_top"] for f in frames])
    rows = [{"time_since_tiling": float(t[i]), "corr": float(corr[i]),
             "ke_whole": float(ke[i].mean()),
             **{f"ke_copy{c}": float(ke[i, c]) for c in range(ncopy)},
             **{f"vx_top_copy{c}": float(vx_top[i, c]) for c in range(ncopy)}}
            for i in range(t.size)]  # fmt: skip
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "parting.csv", rows=rows)
    later = t >= args.skip
    whole = block_spread(t[later], ke[later].mean(axis=1), args.block)
    copy = float(np.mean([block_spread(t[later], ke[later, c], args.block)
                          for c in range(ncopy)]))  # fmt: skip
    mean_ke = float(ke[later].mean())
    parted = t[np.argmax(corr < 0.1)] if (corr < 0.1).any() else float("nan")
    # The same wander from the series of the whole bed and of its parent (the small bed).
    series = {}
    for name, d in (("whole_series", run), ("parent_series", Path(setup["start_from"]))):
        th = read_thermo(d / "thermo.csv")
        f = th["phase"] == "flow"
        tt, kk = th["time"][f], th["ke_per_grain"][f]
        keep = tt >= tt[0] + (args.skip if d == run else 5.0)
        series[f"ke_wander_{name}_{args.block:g}tau"] = (
            block_spread(tt[keep], kk[keep], args.block) / float(kk[keep].mean()))
        series[f"{name}_tau"] = float(tt[keep][-1] - tt[keep][0])
    summary = {"replicate": [nx, ny], "snapshots": int(t.size), "span_tau": float(t[-1]),
               "corr_below_0.1_after_tau": float(parted),
               "corr_mean_after_skip": float(corr[later].mean()),
               "ke_per_grain_after_skip": mean_ke,
               f"ke_wander_whole_{args.block:g}tau": whole / mean_ke,
               f"ke_wander_copy_{args.block:g}tau": copy / mean_ke,
               "wander_ratio_whole_over_copy": whole / copy,
               "ke_series_corr_between_copies": copy_correlation(ke[later]),
               "ke_detrended_corr_between_copies": copy_correlation(ke[later], t[later]),
               f"vx_top{args.top:g}d_series_corr_between_copies": copy_correlation(vx_top[later]),
               f"vx_top{args.top:g}d_detrended_corr_between_copies":
                   copy_correlation(vx_top[later], t[later]),
               **series}  # fmt: skip
    (out / "parting.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))

    fig, (a, b) = plt.subplots(2, 1, figsize=(6.5, 6), sharex=True)
    a.plot(t, corr, "k.-", ms=3)
    a.axhline(0.0, color="0.6", lw=0.8)
    a.set_ylabel("velocity-fluctuation correlation\nwith copy 0 (mean over copies)")
    a.set_title(f"{run.name}: {nx} x {ny} tiling, its copies parting", fontsize=9)
    for c in range(ncopy):
        b.plot(t, ke[:, c], lw=0.7, label=f"copy {c}")
    b.plot(t, ke.mean(axis=1), "k", lw=1.6, label="whole bed")
    b.axvline(args.skip, color="0.6", lw=0.8, ls="--")
    b.set_xlabel("time since the tiling [tau]")
    b.set_ylabel("KE per flowing grain [m g d]")
    b.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(out / "parting.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
