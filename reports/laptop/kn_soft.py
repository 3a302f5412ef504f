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

    python reports/laptop/kn_soft.py runs/kn-soft -o reports/laptop \
        [--laptop reports/laptop/levelled.csv]

writes ``kn_soft.csv`` and ``kn_soft.png`` and prints the README's table. ``--laptop`` adds
the laptop sweep's levelled kn members (kn = 2e5 and 8e5, ``levelled.py``'s rows, the
analysis of 2026-12-17) whose states were not kept: their overlaps are scaled from the kn =
5e4 member's as kn^-p, p fitted to the members here (1 for contacts pressed by the weight
above, 1/2 for collisions).
``paper_kn`` is the kn at which the paper's 100 d bed at 22 deg would have the same static
overlaps (those the weight above sets) at the same fraction of its depth: kn x (100 cos 22) /
(H cos theta), H the bed's depth.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import matplotlib
import numpy as np
import tomllib
from scipy.spatial import cKDTree

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from chuteflow.config import ContactConfig, from_dict  # noqa: E402
from chuteflow.engine import Simulation  # noqa: E402
from chuteflow.files import write_csv  # noqa: E402

PAPER_DEPTH, PAPER_THETA = 100.0, 22.0  # d, deg: Fig. 7's bed
HEIGHTS = ("h/4", "h/2", "3h/4")


def overlaps(run: Path, base_top: float, z_lo: float, z_hi: float) -> np.ndarray:
    """Overlaps [d] of the touching pairs (centres closer than 1 d, equal grains) in the final
    state whose midpoint lies z_lo..z_hi above the base top, a flowing grain in each."""
    sim, _ = Simulation.load(run / "final.npz")
    x = np.array(sim.positions, float)
    box = np.array(sim.box, float)
    x[:, 0] %= box[0]
    x[:, 1] %= box[1]
    x[:, 2] -= x[:, 2].min()
    tree = cKDTree(x, boxsize=[box[0], box[1], 1e6])
    pairs = tree.query_pairs(1.0, output_type="ndarray")
    i, j = pairs.T
    d = x[i] - x[j]
    d[:, :2] -= box[:2] * np.round(d[:, :2] / box[:2])
    r = np.linalg.norm(d, axis=1)
    frozen = np.asarray(sim.frozen, bool)
    zmid = 0.5 * (np.asarray(sim.positions)[i, 2] + np.asarray(sim.positions)[j, 2]) - base_top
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
    with open(run / "analysis" / "profile_mean.csv", newline="") as fh:
        prof = {k: np.array([float(r[k]) for r in rows]) for rows in [list(csv.DictReader(fh))]
                for k in ("z", "shear_rate")}  # fmt: skip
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
           "overlap_from": "measured", "gdot_h2": gdot, "gdot_tc": gdot * c.collision_time(),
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
    """p in overlap ~ kn^-p, fitted to the measured members with gamma_n = 50: 1 where the
    overlaps are set by the weight (enduring contacts), 1/2 where by collisions (v / omega_0)."""
    m = [r for r in rows if r["overlap_from"] == "measured" and r["gamma_n"] == 50.0]
    if len(m) < 2:
        return 1.0
    slope = np.polyfit(np.log([r["kn"] for r in m]), np.log([r["overlap_median"] for r in m]), 1)
    return float(-slope[0])


def laptop_rows(path: Path, ref: dict, p: float) -> list[dict]:
    """The laptop sweep's kn = 2e5 and 8e5 members (levelled windows), overlaps scaled from
    ``ref`` (the kn = 5e4 member here) as kn^-p."""
    names = {"th25_A0_H24_s1": 2e5, "th25_A0_H24_kn800000_s1": 8e5}
    out = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            if r["member"] not in names or r["rule"] != "approach":
                continue
            kn = names[r["member"]]
            scale = (ref["kn"] / kn) ** p
            c = ContactConfig(kn=kn, A=0.0)
            row = {"member": r["member"] + " (laptop sweep)", "kn": kn, "gamma_n": c.gamma_n,
                   "e_n": c.restitution(), "t_c": c.collision_time(),
                   "regime": r["regime"], "approach.state": r["approach.state"],
                   "window_from": float(r["window_from"]), "window_to": float(r["t_stop"]),
                   "ke_per_grain": float(r["ke_per_grain"]), "ke_err": float(r["ke_err"]),
                   "h": float(r["modified_bagnold.h"]),
                   "overlap_median": ref["overlap_median"] * scale,
                   "overlap_mean": ref["overlap_mean"] * scale,
                   "overlap_p90": ref["overlap_p90"] * scale,
                   "overlap_from": f"scaled as kn^-{p:.2f}",
                   "paper_kn": ref["paper_kn"] * kn / ref["kn"],
                   "kappa": float(r["modified_bagnold.kappa"]),
                   "kappa_err": float(r["modified_bagnold.kappa_err"]),
                   "beta": float(r["modified_bagnold.beta"]),
                   "beta_err": float(r["modified_bagnold.beta_err"]),
                   "stress_fit.kappa": float(r["stress_fit.kappa"])}
            for k in HEIGHTS:
                row[f"omega.{k}"] = float(r[f"omega.{k}"])
                row[f"omega_err.{k}"] = float(r[f"omega_err.{k}"])
            out.append(row)
    return out


def figure(rows: list[dict], path: Path) -> None:
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4))
    for r in rows:
        elastic = r["gamma_n"] != 50.0
        mark = "s" if elastic else ("o" if r["overlap_from"] == "measured" else "^")
        for k, colour in zip(HEIGHTS, ("tab:blue", "tab:orange", "tab:green"), strict=True):
            ax.errorbar(r["overlap_median"], r[f"omega.{k}"], r[f"omega_err.{k}"], fmt=mark,
                        color=colour, mfc="none" if elastic else colour, capsize=2,
                        label=k if r is rows[0] else None)  # fmt: skip
        bx.errorbar(r["paper_kn"], r["omega.h/2"], r["omega_err.h/2"], fmt=mark,
                    color="tab:orange", mfc="none" if elastic else "tab:orange", capsize=2)
    ax.set_xscale("log")
    ax.axhline(0, color="0.6", lw=0.8)
    ax.set_xlabel("median overlap in the flowing layer's middle half [d]")
    ax.set_ylabel("Omega (velocity fit)")
    ax.legend(fontsize=8, title="height", title_fontsize=8)
    ax.set_title("A = 0, 25 deg, 24 d: circles measured, triangles scaled,\n"
                 "open squares gamma_n scaled (e_n = 0.88)", fontsize=8)
    bx.set_xscale("log")
    bx.axhline(0, color="0.6", lw=0.8)
    bx.axvline(2e5, color="0.6", ls=":", lw=1)
    bx.set_xlabel("kn of the paper's 100 d bed with the same overlaps [m g / d]")
    bx.set_ylabel("Omega(h/2)")
    bx.set_title("dotted: the paper's kn = 2e5", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sweep_dir")
    ap.add_argument("-o", "--output", default=".")
    ap.add_argument("--laptop", help="levelled.csv of the laptop sweep (kn = 2e5, 8e5 rows)")
    args = ap.parse_args()
    rows = [member(d) for d in sorted((Path(args.sweep_dir) / "members").iterdir())
            if (d / "analysis" / "summary.json").exists() and (d / "final.npz").exists()]
    rows.sort(key=lambda r: (r["kn"], r["gamma_n"]))
    ref = next((r for r in rows if r["kn"] == 5e4), None)
    p = overlap_exponent(rows)
    print(f"median overlap ~ kn^-{p:.3f} over the measured members with gamma_n = 50")
    if args.laptop and ref is not None:
        rows += laptop_rows(Path(args.laptop), ref, p)
    out = Path(args.output)
    write_csv(out / "kn_soft.csv", rows=rows)
    figure(rows, out / "kn_soft.png")
    print("| member | kn | e_n | steady: regime, approach | KE per grain | median overlap [d] "
          "| gdot t_c at h/2 | paper's kn | kappa | beta | Omega h/4, h/2, 3h/4 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ke_err = r.get("ke_err")
        om = ", ".join(f"{r[f'omega.{k}']:.2f} +- {r[f'omega_err.{k}']:.2f}" for k in HEIGHTS)
        gt = r.get("gdot_tc")
        print(f"| {r['member']} | {r['kn']:.3g} | {r['e_n']:.2f} | "
              f"{r['regime']}, {r['approach.state']} | {r['ke_per_grain']:.2f}"
              f"{'' if ke_err is None else f' +- {ke_err:.2f}'} | "
              f"{r['overlap_median']:.2e} ({r['overlap_from']}) | "
              f"{'-' if gt is None else f'{gt:.4f}'} | {r['paper_kn']:.3g} | "
              f"{r['kappa']:.3g} +- {r['kappa_err']:.2g} | {r['beta']:.2g} +- "
              f"{r['beta_err']:.2g} | {om} |")


if __name__ == "__main__":
    main()
