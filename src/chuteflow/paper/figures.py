"""The paper's Figs. 2-8 from a sweep's members, each PNG beside the CSV of its points."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis import plug_eq11
from ..files import read_csv, write_csv
from ..results import judged_at_end
from .members import (
    HEIGHTS,
    Result,
    finite,
    group,
    omega_bounds,
    omega_members,
    steadiness_note,
    study,
    w_points,
)
from .plans import Plan


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, note: str, rows: list[dict[str, Any]], drawn: list[Result]) -> str:
    """Writes the PNG, with the plan's note and how steady the ``drawn`` members were beneath
    it, and its data as CSV."""
    note = f"{note}; {steadiness_note(drawn)}"
    # Wrapped here: matplotlib's wrap=True measures from the text's anchor, so a centred
    # note ran off the figure's right edge.
    width = int(fig.get_figwidth() * 20)
    lines = textwrap.wrap(f"[{note}]", width)
    fig.text(0.5, 0.005, "\n".join(lines), ha="center", va="bottom", fontsize=6.5,
             color="0.35")  # fmt: skip
    fig.tight_layout(rect=(0, 0.02 + 0.02 * len(lines), 1, 1))
    fig.savefig(path.with_suffix(".png"), dpi=120)
    _plt().close(fig)
    if rows:
        write_csv(path.with_suffix(".csv"), rows=rows)
    return path.with_suffix(".png").name


REGIME_STYLE = {"no_flow": ("x", "C3", "no flow"), "steady": ("o", "C2", "steady"),
                "unstable": ("^", "C0", "unstable")}  # fmt: skip


def fig2_phase(res: list[Result], path: Path, note: str) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    rows = []
    for reg, (mk, col, lab) in REGIME_STYLE.items():
        sel = [r for r in study(res, "phase") if r.s.get("regime") == reg]
        ax.scatter([r.theta for r in sel], [r.A for r in sel], marker=mk, c=col, s=60, label=lab)
    # Ringed: the window's own line was beyond tol and the whole flow decided (END_RULE).
    late = [r for r in study(res, "phase") if _by_whole_flow(r)]
    if late:
        ax.scatter([r.theta for r in late], [r.A for r in late], marker="o", s=200,
                   facecolors="none", edgecolors="0.5",
                   label="decided by the whole flow")  # fmt: skip
    for r in study(res, "phase"):
        rows.append({"theta": r.theta, "A": r.A, "size": r.size, "regime": r.s.get("regime"),
                     "by_whole_flow": _by_whole_flow(r),
                     "relative_ke_change": r.get("regime_rule", "relative_ke_change_over_window"),
                     "approach": (r.s.get("approach") or {}).get("state"),
                     "gap": r.get("approach", "gap"),
                     "wander": r.get("approach", "wander"), "member": r.m.name})  # fmt: skip
    ax.set_xlabel(r"$\theta$ [deg]")
    ax.set_ylabel(r"A [$m g d$]")
    ax.set_title("Fig. 2: phase diagram")
    ax.margins(0.12)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(fig, path, note, rows, study(res, "phase"))


def _by_whole_flow(r: Result) -> bool:
    """Whether the member's regime is the end-of-run rule's reading of the whole flow
    (``regime_rule.basis`` "approach"): its window's line changed by more than tol, in a run
    of fixed length or one run until steady that reached max_time without a verdict."""
    return judged_at_end(r.s) and (r.s.get("regime_rule") or {}).get("basis") == "approach"


def fig3_profiles(res: list[Result], pl: Plan, path: Path, note: str) -> str:
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(13, 4.5))
    rows: list[dict[str, Any]] = []
    drawn: list[Result] = []

    def first_seed(rs: list[Result], key) -> list[Result]:
        out: dict[float, Result] = {}
        for r in sorted(rs, key=lambda r: r.m.config.run.seed):
            out.setdefault(key(r), r)
        return [out[k] for k in sorted(out)]

    sets = (
        ("a", [r for r in study(res, "A") if r.theta == pl.ref_theta], lambda r: r.A, "A"),
        ("b", [r for r in study(res, "theta") if r.A == pl.theta_A], lambda r: r.theta,
         r"$\theta$"),
        ("c", study(res, "H"), lambda r: r.size, "H"),
    )  # fmt: skip
    for i, (tag, rs, key, lab) in enumerate(sets):
        for r in first_seed(rs, key):
            p = r.profile()
            if p is None:
                continue
            drawn += [r] if r not in drawn else []
            h = r.s.get("surface_height") or float(p.z.max())
            z = (h - p.z) if tag == "c" else p.z
            ok = p.z <= h + 0.5
            ax[i].plot(p.vx[ok], z[ok], "-o", ms=2, label=f"{lab} = {key(r):g}")
            rows += [{"panel": tag, "member": r.m.name, "value": key(r), "z": float(a),
                      "vx": float(b)} for a, b in zip(z[ok], p.vx[ok], strict=True)]  # fmt: skip
        ax[i].set_xlabel(r"$v_x$ [$\sqrt{gd}$]")
        ax[i].set_ylabel("depth below surface [d]" if tag == "c" else "z above base [d]")
        if tag == "c":
            ax[i].invert_yaxis()
        ax[i].legend(fontsize=7)
    ax[0].set_title(rf"Fig. 3a: A series, $\theta$ = {pl.ref_theta:g}")
    ax[1].set_title(f"Fig. 3b: theta series, A = {pl.theta_A:g}")
    ax[2].set_title("Fig. 3c: H series against depth")
    return _save(fig, path, note, rows, drawn)


def fig4_plug(res: list[Result], pl: Plan, path: Path, note: str) -> str:
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4.5))
    pts = w_points(res, pl)
    rows = []
    if pts:
        x = np.array([p[0] for p in pts])
        l = study(res, "A")[0].m.config.contact.l
        ax[0].errorbar(x, [p[1] for p in pts], yerr=[p[2] for p in pts], fmt="o", capsize=3,
                       label="measured (mean over seeds)")  # fmt: skip
        xx = np.linspace(0, x.max() * 1.05, 50)
        ax[0].plot(xx, [plug_eq11(a, l, pl.ref_theta) for a in xx], "k--", label="eq. 11")
        rows = [{"A": a, "w": m, "w_err": e, "n_seeds": n, "w_eq11": plug_eq11(a, l, pl.ref_theta)}
                for a, m, e, n in pts]  # fmt: skip
    ax[0].set_xlabel(r"A [$m g d$]")
    ax[0].set_ylabel("plug thickness w [d]")
    ax[0].set_title(rf"Fig. 4a: w against A, $\theta$ = {pl.ref_theta:g}")
    ax[0].legend(fontsize=8)
    cand = [r for r in study(res, "A") if r.theta == pl.ref_theta]
    if cand:
        r = max(cand, key=lambda r: (r.A, -r.m.config.run.seed))
        p = r.profile()
        if p is not None:
            ax[1].plot(p.phi, p.z, "-o", ms=2, label=f"A = {r.A:g}")
            h, w = r.s.get("surface_height"), r.s.get("plug_thickness")
            if h is not None and w is not None:
                ax[1].axhline(h - w, color="r", ls="--", lw=1, label="plug boundary")
                ax[1].axhline(h, color="k", ls=":", lw=1, label="surface")
        ax[1].set_xlim(0.3, 0.7)
    ax[1].set_xlabel(r"$\phi$")
    ax[1].set_ylabel("z above base [d]")
    ax[1].set_title("Fig. 4b: volume fraction at the plug")
    ax[1].legend(fontsize=8)
    return _save(fig, path, note, rows, cand)


def fig5_fits(res: list[Result], pl: Plan, path: Path, note: str) -> str | None:
    from .. import figures
    from ..analyze import settle_omega, summarize

    cand = [r for r in study(res, "A") if r.theta == pl.ref_theta]
    if not cand:
        return None
    r = max(cand, key=lambda r: (r.A, -r.m.config.run.seed))
    p = r.profile()
    if p is None:
        return None
    c = r.m.config.contact
    s, objs = summarize(p, r.theta, c.A, c.l)
    settle_omega(s, objs)
    figures.fits(p, s, objs, path.with_suffix(".png"),
                 title=f"Fig. 5: A = {c.A:g}, theta = {r.theta:g} ({r.m.name})\n"
                 + textwrap.fill(f"[{note}; {steadiness_note([r])}]", 120))  # fmt: skip
    write_csv(path.with_suffix(".csv"), {"z": p.z, "vx": p.vx, "phi": p.phi})
    return path.with_suffix(".png").name


_THETA_FILLS = ("full", "none", "left", "bottom")  # Fig. 6: one marker fill per theta


def fig6_omega(res: list[Result], pl: Plan, path: Path, note: str) -> str:
    plt = _plt()
    fig, (ax, ax_s) = plt.subplots(1, 2, figsize=(11, 4.5))
    rows = []
    rs = omega_members(res)
    thetas = sorted({r.theta for r in rs})
    span = max((r.A for r in rs), default=1.0) - min((r.A for r in rs), default=0.0) or 1.0
    for j, th in enumerate(thetas):
        sel = [r for r in rs if r.theta == th]
        dx = 0.015 * span * (j - 0.5 * (len(thetas) - 1))  # side by side, not on top
        for k, (hk, mk) in enumerate(zip(HEIGHTS, ("D", "s", "^"), strict=True)):
            pts = group(sel, lambda r: r.A, lambda r, hk=hk: r.omega(hk),
                         lambda r, hk=hk: r.omega_err(hk))  # fmt: skip
            fill = _THETA_FILLS[min(j, len(_THETA_FILLS) - 1)]
            style = {"fmt": mk, "fillstyle": fill, "mfc": "none" if fill == "none" else f"C{k}",
                     "mec": f"C{k}", "ecolor": f"C{k}", "capsize": 2}  # fmt: skip
            ax.errorbar([p[0] + dx for p in pts], [p[1] for p in pts], yerr=[p[2] for p in pts],
                        label=rf"$\theta$={th:g}, z={hk}", **style)  # fmt: skip
            rows += [{"theta": th, "height": hk, "A": a, "omega": m, "omega_err": e, "n": n}
                     for a, m, e, n in pts]  # fmt: skip
            # Omega bounded below only (kappa zero within its errors): the 95 % bound, an arrow.
            lo = omega_bounds(sel, lambda r: r.A, hk)
            if lo:
                ax.errorbar([p[0] + dx for p in lo], [p[1] for p in lo],
                            yerr=[p[1] for p in lo], lolims=True, **style)  # fmt: skip
                rows += [{"theta": th, "height": hk, "A": a, "omega_lower": m, "n": n}
                         for a, m, _, n in lo]  # fmt: skip
            # Omega / (1 + Omega): a value with an error also where Omega has only a bound.
            sh = [p for p in group(sel, lambda r: r.A,
                                   lambda r, hk=hk: r.get("linear_share", hk),
                                   lambda r, hk=hk: r.get("linear_share_err", hk))
                  if finite(p[1])]  # fmt: skip
            ax_s.errorbar([p[0] + dx for p in sh], [p[1] for p in sh],
                          yerr=[p[2] if finite(p[2]) else math.nan for p in sh],
                          **style)  # fmt: skip
            rows += [{"theta": th, "height": hk, "A": a, "linear_share": m,
                      "linear_share_err": e, "n": n} for a, m, e, n in sh]  # fmt: skip
    ax_s.axhline(1.0, color="k", lw=0.6)
    ax_s.set_xlabel(r"A [$m g d$]")
    ax_s.set_ylabel(r"$\Omega / (1 + \Omega) = \beta / (\beta + \kappa \dot\gamma)$")
    ax_s.set_title("the linear term's share of the stress (1: Bingham, 0: Bagnold)",
                   fontsize=9)  # fmt: skip
    ax.set_xlabel(r"A [$m g d$]")
    ax.set_ylabel(r"$\Omega = \beta / (\kappa \dot\gamma)$")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_title("Fig. 6: Omega against A (closed: lowest theta, then open, half, ...;\n"
                 "thetas side by side; arrows: 95 % lower bounds)", fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    return _save(fig, path, note, rows, rs)


def fig7_kn(res: list[Result], path: Path, note: str) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    rows = []
    for k, (hk, mk) in enumerate(zip(HEIGHTS, ("D", "s", "^"), strict=True)):
        pts = group(study(res, "kn"), lambda r: r.kn, lambda r, hk=hk: r.omega(hk),
                     lambda r, hk=hk: r.omega_err(hk))  # fmt: skip
        ax.errorbar([p[0] for p in pts], [p[1] for p in pts], yerr=[p[2] for p in pts], fmt=mk,
                    color=f"C{k}", capsize=2, label=f"z = {hk}")  # fmt: skip
        rows += [{"height": hk, "kn": a, "omega": m, "omega_err": e} for a, m, e, _ in pts]
    ax.set_xscale("log")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_xlabel(r"$k_n$ [$m g / d$]")
    ax.set_ylabel(r"$\Omega$")
    ax.set_title("Fig. 7: Omega against kn, A = 0")
    ax.legend(fontsize=8)
    return _save(fig, path, note, rows, study(res, "kn"))


def _lifetime_hist(rs: list[Result]) -> tuple[np.ndarray, np.ndarray] | None:
    """Summed histogram (0.01 tau bins) over the members, or None."""
    total: dict[float, float] = {}
    for r in rs:
        f = r.dir / "analysis" / "contact_lifetimes_hist.csv"
        if not f.exists():
            continue
        _, d = read_csv(f)
        for lo, c in zip(d["t_lo"], d["count"], strict=True):
            total[round(lo, 4)] = total.get(round(lo, 4), 0.0) + c
    if not total:
        return None
    lo = np.array(sorted(total))
    return lo, np.array([total[x] for x in lo])


def _survival_panel(ax, rs: list[Result], csv: Path) -> None:
    rows: dict[str, list[float]] = {"A": [], "seed": [], "t": [], "survival": [],
                                    "survival_err": []}
    As = sorted({r.A for r in rs})
    cmap = _plt().get_cmap("viridis")
    for r in sorted(rs, key=lambda r: (r.A, r.m.config.run.seed)):
        f = r.dir / "analysis" / "contact_survival.csv" if r.dir is not None else None
        if f is None or not f.exists():
            continue
        _, d = read_csv(f)
        col = cmap(As.index(r.A) / max(len(As) - 1, 1))
        s03 = r.get("contact_lifetimes", "survival_0.3tau")
        lab = f"A = {r.A:g}, seed {r.m.config.run.seed}" + (
            f": S(0.3) = {s03:.2f}" if s03 is not None else "")
        ax.step(d["t"], d["survival"], where="post", color=col, label=lab, lw=1)
        for k, v in (("A", r.A), ("seed", r.m.config.run.seed)):
            rows[k] += [v] * d["t"].size
        for k in ("t", "survival", "survival_err"):
            rows[k] += d[k].tolist()
    if rows["t"]:
        write_csv(csv, rows)
    ax.axvline(0.3, color="r", ls="--", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel(r"contact duration $t$ [$\tau$]")
    ax.set_ylabel(r"$S(t)$: share lasting longer (open ones censored)")
    ax.set_title("beyond the paper: contact survival (Kaplan-Meier)")
    ax.legend(fontsize=7)


def fig8_lifetimes(res: list[Result], pl: Plan, path: Path, note: str) -> str:
    """The paper's histogram at the weakest and strongest A, and beside it (beyond the paper)
    every A member's survival S(t), the contacts still open at the end censored
    (``analysis.ContactSurvival``; its data in ``*_survival.csv``)."""
    plt = _plt()
    fig, (ax, ax_s) = plt.subplots(1, 2, figsize=(11, 4.5))
    rs = [r for r in study(res, "A") if r.theta == pl.ref_theta]
    _survival_panel(ax_s, rs, path.with_name(path.stem + "_survival.csv"))
    rows = []
    if rs:
        for a, col in ((min(r.A for r in rs), "k"), (max(r.A for r in rs), "0.55")):
            h = _lifetime_hist([r for r in rs if r.A == a])
            if h is None:
                continue
            lo, c = h
            p = c / c.sum()
            # Drawn in 0.05 tau bins (the data file keeps 0.01 tau); the paper removes the first
            # (0-0.01 tau) bin, which here is left out of the first drawn bin.
            keep = lo > 0.005
            lo5 = np.floor(lo[keep] / 0.05 + 1e-9) * 0.05
            edges = np.unique(lo5)
            p5 = np.array([p[keep][lo5 == e].sum() for e in edges])
            ax.step(edges, p5, where="post", color=col, label=f"A = {a:g}")
            rows += [{"A": a, "t_lo": float(x), "count": float(y), "fraction": float(z)}
                     for x, y, z in zip(lo, c, p, strict=True)]  # fmt: skip
    ax.axvline(0.3, color="r", ls="--", lw=1)
    ax.set_yscale("log")
    ax.set_xlabel(r"contact duration [$\tau$]")
    ax.set_ylabel("fraction of contacts per 0.05 tau bin")
    ax.set_title(rf"Fig. 8: contact lifetimes, $\theta$ = {pl.ref_theta:g}")
    ax.legend(fontsize=8)
    return _save(fig, path, note, rows, rs)
