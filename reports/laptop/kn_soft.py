"""Claim (iv) with softer grains: Omega against the grains' softness at A = 0 (paper Fig. 7).

The paper finds a residual linear term without cohesion (Omega > 0 at A = 0, H = 100 d,
22 deg) that falls as kn rises, and puts it down to the grains' finite stiffness. Its measure
of softness is kn alone; what a Hookean contact feels is its overlap, delta = f / kn, with f
set by the weight above: the overlaps scale as the pressure over kn, and a bed 100 d deep
presses about 4 times harder at the same fraction of its depth than one 24 d deep. Each
member of ``sweeps/kn-soft.toml`` is analysed on the window its approach rule levelled on
(its own ``analysis/summary.json``) and measured on its final state: the touching pairs'
overlaps in the middle half of the flowing layer (z = h/4 to 3h/4 above the base), and the
shear rate at h/2 in units of the collision time, gdot t_c::

    python reports/laptop/kn_soft.py runs/kn-soft -o reports/laptop

writes ``kn_soft.csv`` and ``kn_soft.png`` and prints the README's table, and the exponent p
of overlap ~ kn^-p across the members (1 for contacts pressed by the weight above, 1/2 for
collisions, whose overlap is v / omega_0).
``paper_kn`` is the kn at which the paper's 100 d bed at 22 deg would have the same static
overlaps (those the weight above sets) at the same fraction of its depth: kn x (100 cos 22) /
(H cos theta), H the bed's depth.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib
import matplotlib.ticker
import numpy as np
import tomllib
from scipy.spatial import cKDTree

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from chuteflow.config import from_dict  # noqa: E402
from chuteflow.engine import Simulation  # noqa: E402
from chuteflow.files import read_csv, write_csv  # noqa: E402
from chuteflow.paper.claims import SIGNIFICANT  # noqa: E402
from chuteflow.paper.members import spearman  # noqa: E402

PAPER_DEPTH, PAPER_THETA = 100.0, 22.0  # d, deg: Fig. 7's bed
HEIGHTS = ("h/4", "h/2", "3h/4")


def overlaps(run: Path, base_top: float, z_lo: float, z_hi: float) -> np.ndarray:
    """Overlaps [d] of the touching pairs (centres closer than 1 d, equal grains) in the final
    state whose midpoint lies z_lo..z_hi above the base top, a flowing grain in each."""
    sim, _ = Simulation.load(run / "final.npz")
    x = np.array(sim.positions, float)
    z = x[:, 2] - base_top
    box = np.array(sim.box, float)
    x[:, 0] %= box[0]
    x[:, 1] %= box[1]
    x[:, 2] -= x[:, 2].min()  # the tree's box starts at 0
    tree = cKDTree(x, boxsize=[box[0], box[1], 1e6])
    pairs = tree.query_pairs(1.0, output_type="ndarray")
    i, j = pairs.T
    d = x[i] - x[j]
    d[:, :2] -= box[:2] * np.round(d[:, :2] / box[:2])
    r = np.linalg.norm(d, axis=1)
    frozen = np.asarray(sim.frozen, bool)
    zmid = 0.5 * (z[i] + z[j])
    keep = ~(frozen[i] & frozen[j]) & (zmid >= z_lo) & (zmid <= z_hi)
    return 1.0 - r[keep]


def member(run: Path) -> dict:
    cfg = from_dict(tomllib.loads((run / "config.toml").read_text()))
    s = json.loads((run / "analysis" / "summary.json").read_text())
    setup = json.loads((run / "setup.json").read_text())
    halt = json.loads((run / "halt.json").read_text())
    c = cfg.contact
    mb, sf = s["modified_bagnold"], s["stress_fit"]
    h = float(mb["h"])
    _, prof = read_csv(run / "analysis" / "profile_mean.csv")
    gdot = float(np.interp(0.5 * h, prof["z"], prof["shear_rate"]))
    ov = overlaps(run, setup["base_top"], 0.25 * h, 0.75 * h)
    depth = s["surface_height"]
    row = {"member": run.name, "kn": c.kn, "gamma_n": c.gamma_n, "e_n": c.restitution(),
           "t_c": c.collision_time(), "regime": halt["regime"],
           "approach.state": s["approach"]["state"] if s.get("approach") else None,
           "window_from": s["steady_window"][0], "window_to": s["steady_window"][1],
           "ke_per_grain": s["regime_rule"]["ke_per_grain"],
           "ke_err": s["regime_rule"].get("ke_per_grain_err"),
           "depth": depth, "h": h, "pairs": ov.size, "overlap_median": float(np.median(ov)),
           "overlap_mean": float(ov.mean()), "overlap_p90": float(np.quantile(ov, 0.9)),
           "gdot_h2": gdot, "gdot_tc": gdot * c.collision_time(),
           "paper_kn": paper_kn(c.kn, depth, cfg.run.theta),
           "kappa": mb["kappa"], "kappa_err": mb["kappa_err"], "beta": mb["beta"],
           "beta_err": mb["beta_err"], "stress_fit.kappa": sf["kappa"],
           "stress_fit.beta": sf["beta"], "stress_fit.beta_err": sf["beta_err"]}
    for k in HEIGHTS:
        row[f"omega.{k}"] = s["omega"][k]
        row[f"omega_err.{k}"] = s["omega_err"][k]
        row[f"stress_fit.omega.{k}"] = sf["omega"][k]
        row[f"stress_fit.omega_err.{k}"] = sf["omega_err"][k]
    return row


def paper_kn(kn: float, depth: float, theta: float) -> float:
    """The kn at which the paper's bed has this bed's overlaps at the same fraction of its
    depth: the pressure there scales as depth x cos(theta)."""
    return kn * PAPER_DEPTH * math.cos(math.radians(PAPER_THETA)) / (
        depth * math.cos(math.radians(theta)))


def overlap_exponent(rows: list[dict]) -> float:
    """p in overlap ~ kn^-p, fitted to the members with gamma_n = 50: 1 where the overlaps are
    set by the weight (enduring contacts), 1/2 where by collisions (v / omega_0)."""
    m = [r for r in rows if r["gamma_n"] == 50.0]
    if len(m) < 2:
        return 1.0
    slope = np.polyfit(np.log([r["kn"] for r in m]), np.log([r["overlap_median"] for r in m]), 1)
    return float(-slope[0])


def verdict(rows: list[dict], key: str) -> str:
    """Claim (iv)'s test (``paper.claims.omega_falls_with_kn``) on Omega(h/2) of one fit over
    the members with gamma_n = 50, the realisations at one kn averaged (their errors as
    independent): a negative rank correlation with kn and a fall from the softest to the
    stiffest larger than SIGNIFICANT sigma."""
    by: dict[float, list[dict]] = {}
    for r in rows:
        if r["gamma_n"] == 50.0:
            by.setdefault(r["kn"], []).append(r)
    kns = sorted(by)
    if len(kns) < 2:
        return f"{key}: {len(kns)} stiffness(es)"
    value, error = f"{key}.h/2", f"{key.replace('omega', 'omega_err')}.h/2"
    om = [float(np.mean([r[value] for r in by[k]])) for k in kns]
    err = [math.sqrt(sum(r[error] ** 2 for r in by[k])) / len(by[k]) for k in kns]
    rho = spearman(kns, om)
    fall, sd = om[0] - om[-1], math.hypot(err[0], err[-1])
    held = rho < 0 and fall > SIGNIFICANT * sd
    each = ", ".join(f"{k:.3g}: {o:.2f} +- {e:.2f} ({len(by[k])})"
                     for k, o, e in zip(kns, om, err, strict=True))  # fmt: skip
    return (f"{key}(h/2) by kn (realisations): {each}; Spearman rho {rho:.2f}, fall from the "
            f"softest to the stiffest {fall:.2f} +- {sd:.2f} ({fall / sd:.1f} sigma): "
            f"{'held' if held else 'not held'}")


def figure(rows: list[dict], path: Path) -> None:
    """Omega(h/2) of both fits against the overlap (left) and the paper's kn (right)."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    fits = (("omega", "velocity fit (modified Bagnold)", "o", "tab:blue"),
            ("stress_fit.omega", "stress fit (measured sigma_xz)", "D", "tab:red"))
    for ax, x in zip(axes, ("overlap_median", "paper_kn"), strict=True):
        for key, label, mark, colour in fits:
            for elastic in (False, True):
                sel = [r for r in rows if (r["gamma_n"] != 50.0) == elastic]
                if not sel:
                    continue
                ax.errorbar([r[x] for r in sel], [r[f"{key}.h/2"] for r in sel],
                            [r[f"{key.replace('omega', 'omega_err')}.h/2"] for r in sel],
                            fmt=mark, color=colour, mfc="none" if elastic else colour,
                            capsize=2, label=label + (", e_n = 0.88" if elastic else ""))
        ax.set_xscale("log")
        ax.xaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.axhline(0, color="0.6", lw=0.8)
        ax.set_ylabel("Omega(h/2)")
    axes[0].set_xlabel("median overlap in the flowing layer's middle half [d]")
    axes[0].legend(fontsize=7)
    axes[0].set_title("A = 0, 25 deg, 24 d bed; filled: gamma_n = 50", fontsize=8)
    axes[1].axvline(2e5, color="0.6", ls=":", lw=1)
    axes[1].set_xlabel("the paper's kn with these static overlaps (100 d bed) [m g/d]")
    axes[1].set_title("dotted: the paper's kn = 2e5", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sweep_dir")
    ap.add_argument("-o", "--output", default=".")
    args = ap.parse_args()
    rows = [member(d) for d in sorted((Path(args.sweep_dir) / "members").iterdir())
            if (d / "analysis" / "summary.json").exists() and (d / "final.npz").exists()]
    rows.sort(key=lambda r: (r["kn"], r["gamma_n"]))
    p = overlap_exponent(rows)
    print(f"median overlap ~ kn^-{p:.3f} over the members with gamma_n = 50")
    for key in ("omega", "stress_fit.omega"):
        print(verdict(rows, key))
    out = Path(args.output)
    write_csv(out / "kn_soft.csv", rows=rows)
    figure(rows, out / "kn_soft.png")
    print("| member | kn | e_n | steady: regime, approach | KE per grain | median overlap [d] "
          "| gdot t_c at h/2 | paper's kn | kappa | beta | Omega h/4, h/2, 3h/4 | "
          "stress fit: beta, Omega(h/2) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ke_err = r["ke_err"]
        om = ", ".join(f"{r[f'omega.{k}']:.2f} +- {r[f'omega_err.{k}']:.2f}" for k in HEIGHTS)
        print(f"| {r['member']} | {r['kn']:.3g} | {r['e_n']:.2f} | "
              f"{r['regime']}, {r['approach.state']} | {r['ke_per_grain']:.2f}"
              f"{'' if ke_err is None else f' +- {ke_err:.2f}'} | "
              f"{r['overlap_median']:.2e} | {r['gdot_tc']:.4f} | {r['paper_kn']:.3g} | "
              f"{r['kappa']:.3g} +- {r['kappa_err']:.2g} | {r['beta']:.2g} +- "
              f"{r['beta_err']:.2g} | {om} | {r['stress_fit.beta']:.2f} +- "
              f"{r['stress_fit.beta_err']:.2f}, {r['stress_fit.omega.h/2']:.2f} +- "
              f"{r['stress_fit.omega_err.h/2']:.2f} |")


if __name__ == "__main__":
    main()
