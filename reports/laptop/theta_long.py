"""Omega against theta on longer windows: the theta series of the laptop report, continued.

The report's theta series (A = 0.025 and 0.05 at 25, 26, 27 deg) averaged 60 tau per member, and
Omega's fall or rise with theta came out under 2 sigma. This continues each of the six members
from its final (steady) state for ``--tau`` more tau with the same configuration, analyses the
whole continuation as one window (``chuteflow analyze --window``, so its jackknife has blocks of
a sixth of it) and tabulates Omega from the velocity fit and from the measured stress's fit,
beta and kappa of both, and how steady each continuation was::

    python reports/laptop/theta_long.py runs/paper-laptop-levelled -o runs/theta-long \\
        --report reports/laptop

writes ``theta_long.csv`` and ``theta_long.png`` (Omega(h/2) against theta, both fits, both A)
into ``--report`` and prints the table of ``reports/laptop/README.md``. A finished
continuation is not run again (``--reanalyze`` analyses it again). ``--replicate NX NY`` tiles
each member first (a wider bed, ``chuteflow run --replicate``), ``--parts K`` also analyses K
equal pieces of each window, ``--skip`` sets the tau left out at the start and ``--set`` passes
settings to the runs ("A wider bed" in ``reports/laptop/README.md``).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import matplotlib
import tomllib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from chuteflow.analysis import mean_with_error  # noqa: E402
from chuteflow.config import from_dict  # noqa: E402
from chuteflow.files import write_csv  # noqa: E402
from chuteflow.io import read_thermo  # noqa: E402
from chuteflow.results import lookup  # noqa: E402

MEMBERS = {(a, th): name for a, names in (
    (0.025, ("th25_A0.025_H24_s1_fromA0", "th26_A0.025_H24_s1_fromth25",
             "th27_A0.025_H24_s1_fromth25")),
    (0.05, ("th25_A0.05_H24_s1", "th26_A0.05_H24_s1_fromth25", "th27_A0.05_H24_s1_fromth25")))
    for th, name in zip((25.0, 26.0, 27.0), names, strict=True)}  # fmt: skip
KEYS = ("modified_bagnold.kappa", "modified_bagnold.kappa_err", "modified_bagnold.beta",
        "modified_bagnold.beta_err", "modified_bagnold.h", "omega.h/2", "omega_err.h/2",
        "omega_lower.h/2", "stress_fit.kappa", "stress_fit.kappa_err", "stress_fit.beta",
        "stress_fit.beta_err", "stress_fit.omega.h/2", "stress_fit.omega_err.h/2",
        "plug_thickness", "plug_thickness_err", "jackknife.drift.omega.h/2",
        "jackknife.drift_err.omega.h/2",
        "contact_lifetimes.fraction_longer_than_0.3tau")  # fmt: skip


SKIP = 5.0  # tau left out at the start of a continuation (--skip)


def windows(t, parts: int = 0, skip: float = SKIP) -> list[tuple[float, float]]:
    """The averaging window (the continuation but its first ``skip`` tau, or a tenth of a
    short one), then ``parts`` equal pieces of it [tau]."""
    lo, hi = float(t[0] + min(skip, 0.1 * float(t[-1] - t[0]))), float(t[-1])
    step = (hi - lo) / max(parts, 1)
    return [(lo, hi)] + [(lo + k * step, lo + (k + 1) * step) for k in range(parts)]


def analysis_dir(out: Path, part: int) -> Path:
    return out / ("analysis" if part == 0 else f"analysis_part{part}")


def continue_member(src: Path, out: Path, tau: float, reanalyze: bool = False,
                    replicate: tuple[int, int] | None = None,
                    sets: list[str] | None = None, parts: int = 0,
                    skip: float = SKIP) -> Path:  # fmt: skip
    """``chuteflow run`` from ``src``'s final state for ``tau`` more, same configuration
    (``replicate``: tiled so, ``chuteflow run --replicate``), then ``chuteflow analyze`` on
    it, and on each of ``parts`` pieces of its window (only that with ``reanalyze``, where it
    ran already)."""
    if all((analysis_dir(out, k) / "summary.json").exists() for k in range(parts + 1)) and \
            not reanalyze:  # fmt: skip
        return out
    cfg = from_dict(tomllib.loads((src / "config.toml").read_text()))
    steps = int(round(tau / cfg.run.dt))
    cmd = ["chuteflow", "run", str(src / "config.toml"), "--start-from", str(src),
           "--until", "steps", "--set", f"run.steps={steps}", "--threads", "1", "--quiet",
           "-o", str(out)]  # fmt: skip
    if replicate:
        cmd += ["--replicate", *map(str, replicate)]
    for item in sets or []:
        cmd += ["--set", item]
    if (out / "checkpoint.npz").exists():
        cmd.append("--resume")
    if not (out / "final.npz").exists():
        subprocess.run(cmd, check=True)
    th = read_thermo(out / "thermo.csv")
    t = th["time"][th["phase"] == "flow"]
    for k, (lo, hi) in enumerate(windows(t, parts, skip)):
        subprocess.run(["chuteflow", "analyze", str(out), "--window", f"{lo:g}", f"{hi:g}",
                        "-o", str(analysis_dir(out, k))], check=True,
                       capture_output=True)  # fmt: skip
    return out


def row(a: float, theta: float, d: Path, part: int = 0, parts: int = 0,
        skip: float = SKIP) -> dict[str, float | str | None]:  # fmt: skip
    """The numbers of one member's window (``part`` 0) or of piece ``part`` of ``parts``."""
    s = json.loads((analysis_dir(d, part) / "summary.json").read_text())
    th = read_thermo(d / "thermo.csv")
    flow = th["phase"] == "flow"
    t, ke = th["time"][flow], th["ke_per_grain"][flow]
    lo, hi = windows(t, parts, skip)[part]
    sel = (t >= lo) & (t <= hi)
    block = min(5.0, 0.05 * float(t[-1] - t[0]))
    mean, err = mean_with_error(t[sel], ke[sel], block)
    half = t[sel][0] + 0.5 * (t[sel][-1] - t[sel][0])
    first, _ = mean_with_error(t[sel & (t < half)], ke[sel & (t < half)], block)
    last, _ = mean_with_error(t[sel & (t >= half)], ke[sel & (t >= half)], block)
    out: dict[str, float | str | None] = {
        "A": a, "theta": theta, "member": d.name, "part": part,
        "window_tau": float(t[sel][-1] - t[sel][0]),
        "ke_per_grain": mean, "ke_err": err, "ke_change_halves": last / first - 1.0}
    out.update({k: lookup(s, k) for k in KEYS})
    return out


def figure(rows: list[dict], path: Path, size: str) -> None:
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for k, a in enumerate(sorted({r["A"] for r in rows})):
        sel = sorted((r for r in rows if r["A"] == a), key=lambda r: r["theta"])
        for dx, key, mk, lab in ((-0.05, "omega", "o", "velocity fit"),
                                 (0.05, "stress_fit.omega", "s", "measured stress's fit")):
            y = [r[f"{key}.h/2"] for r in sel]
            e = [r[f"{key.replace('omega', 'omega_err')}.h/2"] for r in sel]
            ax.errorbar([r["theta"] + dx for r in sel], [math.nan if v is None else v for v in y],
                        yerr=[math.nan if v is None else v for v in e], fmt=mk, color=f"C{k}",
                        mfc="none" if mk == "s" else f"C{k}", capsize=2,
                        label=f"A = {a:g}, {lab}")  # fmt: skip
    ax.set_xlabel(r"$\theta$ [deg]")
    ax.set_ylabel(r"$\Omega(h/2) = \beta / (\kappa \dot\gamma)$")
    ax.set_yscale("log")
    ax.set_xticks([25, 26, 27])
    ax.set_title(f"Omega against theta, continued steady flows ({size})", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("paper_run", help="the laptop report's run directory (its members/ are "
                                      "continued), or with --flat a folder of runs by name")
    ap.add_argument("--flat", action="store_true",
                    help="paper_run holds the runs themselves (say an earlier -o of this script, "
                         "to continue the continuations)")
    ap.add_argument("--only", nargs="*", default=None, help="continue only these members")
    ap.add_argument("-o", "--output", required=True, help="where the continuations go")
    ap.add_argument("--report", default="reports/laptop", help="where the table goes")
    ap.add_argument("--tau", type=float, default=100.0, help="tau of flow to add")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--replicate", type=int, nargs=2, metavar=("NX", "NY"),
                    help="tile each member NX x NY times first (a wider bed, already flowing)")
    ap.add_argument("--skip", type=float, default=SKIP,
                    help="tau left out at the start of each continuation (default %(default)g; "
                         "a tiled bed's copies must part first)")
    ap.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                    help="another setting for the continuations (chuteflow run --set)")
    ap.add_argument("--name", default="theta_long",
                    help="stem of the table and figure in --report (default %(default)s)")
    ap.add_argument("--parts", type=int, default=0,
                    help="also analyse this many equal pieces of each window (rows with part "
                         "1, 2, ...; the figure shows the whole windows)")
    ap.add_argument("--reanalyze", action="store_true",
                    help="analyse the finished continuations again (after a change to the "
                         "analysis)")  # fmt: skip
    args = ap.parse_args()
    src = Path(args.paper_run) if args.flat else Path(args.paper_run) / "members"
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    chosen = [k for k in MEMBERS if args.only is None or MEMBERS[k] in args.only]
    with ThreadPoolExecutor(args.workers) as pool:
        done = dict(zip(chosen, pool.map(
            lambda key: continue_member(src / MEMBERS[key], out / MEMBERS[key], args.tau,
                                        args.reanalyze, args.replicate, args.set,
                                        args.parts, args.skip),
            chosen), strict=True))  # fmt: skip
    rows = [row(a, th, d, k, args.parts, args.skip) for (a, th), d in done.items()
            for k in range(args.parts + 1)]
    rep = Path(args.report)
    write_csv(rep / f"{args.name}.csv", rows=rows)
    g = from_dict(tomllib.loads((next(iter(done.values())) / "config.toml").read_text())).geometry
    figure([r for r in rows if r["part"] == 0], rep / f"{args.name}.png",
           f"{g.Lx:g} x {g.Ly:g} x {g.H:g} d")

    def pm(r: dict, v: str, e: str, fmt: str = ".3g") -> str:
        return "-" if r[v] is None else f"{r[v]:{fmt}} +- {r[e]:.2g}"

    print("| A | theta | part | window [tau] | KE per grain | KE, 2nd half / 1st - 1 "
          "| contacts > 0.3 tau | beta: velocity, stress | kappa: velocity, stress "
          "| Omega(h/2): velocity, stress | Omega(h/2) change across the window |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        mb, sf = "modified_bagnold.", "stress_fit."
        frac = r["contact_lifetimes.fraction_longer_than_0.3tau"]
        print(f"| {r['A']:g} | {r['theta']:g} | {r['part'] or 'all'} | "
              f"{r['window_tau']:.0f} | "
              f"{r['ke_per_grain']:.2f} +- {r['ke_err']:.2f} | "
              f"{100 * r['ke_change_halves']:+.1f} % | {frac if frac is None else f'{frac:.2f}'} | "
              f"{pm(r, mb + 'beta', mb + 'beta_err')}, {pm(r, sf + 'beta', sf + 'beta_err')} | "
              f"{pm(r, mb + 'kappa', mb + 'kappa_err')}, {pm(r, sf + 'kappa', sf + 'kappa_err')} | "
              f"{pm(r, 'omega.h/2', 'omega_err.h/2')}, "
              f"{pm(r, sf + 'omega.h/2', sf + 'omega_err.h/2')} | "
              f"{pm(r, 'jackknife.drift.omega.h/2', 'jackknife.drift_err.omega.h/2', '+.3g')} |")


if __name__ == "__main__":
    main()
