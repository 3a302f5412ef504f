"""Figures (matplotlib, PNG) for the analysis; the data behind each is written beside it."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .analysis import Profile  # noqa: E402
from .results import law_text, omega_parts  # noqa: E402


def profiles(p: Profile, s: dict[str, Any], objs: dict[str, Any], theta: float,
             path: Path) -> None:  # fmt: skip
    """v_x, phi and stress against height, with the plug boundary and the momentum balance."""
    ncol = 3 if p.tau is not None else 2
    fig, ax = plt.subplots(1, ncol, figsize=(4 * ncol, 5), sharey=True)
    p = _filled(p)
    h = s["surface_height"]
    w = s["plug_thickness"]
    ax[0].errorbar(p.vx, p.z, xerr=p.vx_err, fmt="o", ms=3, label="measured")
    ax[0].set_xlabel(r"$v_x$ [$\sqrt{gd}$]")
    ax[0].set_ylabel("z above base [d]")
    ax[1].plot(p.phi, p.z, "o-", ms=3)
    ax[1].set_xlabel(r"$\phi$ (axis: the bed's interior)")
    interior = (p.z > 1.0) & (p.z < h - 0.5)
    if interior.sum() >= 2:
        ax[1].set_xlim(p.phi[interior].min() - 0.01, p.phi[interior].max() + 0.01)
    dens = s.get("plug_density") or {}
    if all(dens.get(k) is not None for k in ("jump", "jump_err", "phi_top", "phi_below")):
        lo, mid, top = dens["layers"]
        ax[1].axhspan(mid, top, color="C3", alpha=0.12, label=f"top layer {dens['phi_top']:.3f}")
        ax[1].axhspan(lo, mid, color="C0", alpha=0.12, label=f"below {dens['phi_below']:.3f}")
        ax[1].set_title(f"jump {dens['jump']:+.4f} $\\pm$ {dens['jump_err']:.4f}", fontsize=8)
        ax[1].legend(fontsize=7)
    for a in ax:
        a.axhline(h, color="k", lw=0.8, ls=":", label="free surface")
        if w is not None and w > 0:
            a.axhline(h - w, color="r", lw=1, ls="--", label=f"plug ({s['plug_method']})")
            e, edge = s.get("plug_thickness_err"), s.get("plug_edge")
            if edge:  # how wide the interface is, and (darker) where it is known to be
                a.axhspan(h - w - edge, h - w + edge, color="r", alpha=0.06, lw=0)
            if e:
                a.axhspan(h - w - e, h - w + e, color="r", alpha=0.18, lw=0)
        if s.get("plug_thickness_eq11"):
            a.axhline(h - s["plug_thickness_eq11"], color="g", lw=1, ls="-.", label="eq. 11")
        mb = s.get("modified_bagnold") or {}
        if mb.get("h_from") == "fit" and mb.get("h") is not None and mb["h"] < h:
            a.axhline(mb["h"], color="m", lw=1, ls="-", label="yield point (modified Bagnold)")
    if p.tau is not None:
        th = math.radians(theta)
        rho = p.rho
        dz = np.gradient(p.z)
        above = np.cumsum((rho * dz)[::-1])[::-1] - 0.5 * rho * dz
        ax[2].plot(p.tau, p.z, "o", ms=3, label=r"$\tau=-\sigma_{zx}$")
        ax[2].plot(p.szz, p.z, "s", ms=3, label=r"$\sigma_{zz}$")
        ax[2].plot(math.sin(th) * above, p.z, "-", color="C0", label=r"$g\sin\theta\int\rho$")
        ax[2].plot(math.cos(th) * above, p.z, "-", color="C1", label=r"$g\cos\theta\int\rho$")
        ax[2].set_xlabel(r"stress [$mg/d^2$]")
        ax[2].legend(fontsize=7)
    ax[0].legend(fontsize=7)
    fig.suptitle(f"theta = {theta} deg, A = {s['A']}, regime: {s['regime']}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _filled(p: Profile) -> Profile:
    # Bins with grains in them (empty bins above the surface have no velocity).
    k = p.phi > 0.02
    return Profile(z=p.z[k], phi=p.phi[k], vx=p.vx[k],
                   vx_err=None if p.vx_err is None else p.vx_err[k],
                   tau=None if p.tau is None else p.tau[k],
                   szz=None if p.szz is None else p.szz[k])  # fmt: skip


def fits(p: Profile, s: dict[str, Any], objs: dict[str, Any], path: Path,
         title: str = "") -> None:  # fmt: skip
    """Bagnold and modified-Bagnold fits over the data (as the paper's Fig. 5); ``objs`` as
    ``analyze.summarize`` returns them."""
    bag, mod = objs["bagnold"], objs["modified_bagnold"]
    p = _filled(p)
    fig, ax = plt.subplots(1, 2, figsize=(9, 4.5))
    ax[0].errorbar(p.z, p.vx, yerr=p.vx_err, fmt="o", ms=3, color="k", label="measured")
    bag.plot(ax[0])
    mod.plot(ax[0])
    ax[0].set_xlabel("z above base [d]")
    ax[0].set_ylabel(r"$v_x$ [$\sqrt{gd}$]")
    ax[0].legend(fontsize=7)
    inside = (p.z > 0) & (p.z < s["surface_height"])
    zz, vv = p.z[inside], p.vx[inside]
    ax[1].plot(zz, vv - bag.velocity(zz), "bo", ms=3,
               label=f"Bagnold, rms {bag.rms_residual:.3g}")  # fmt: skip
    ax[1].plot(zz, vv - mod.velocity(zz), "rs", ms=3,
               label=f"modified, rms {mod.rms_residual:.3g}")  # fmt: skip
    ax[1].axhline(0, color="k", lw=0.5)
    ax[1].set_xlabel("z above base [d]")
    ax[1].set_ylabel("residual [$\\sqrt{gd}$]")
    ax[1].legend(fontsize=8)
    # The summary's errors: the jackknife's where it saw more than the fit (analyze); where
    # kappa is 0 within its error Omega has no value, only its bound.
    values, shares, bounded = omega_parts(s)
    fig.suptitle((title + "\n" if title else "") + f"Omega: {values}"
                 + (" (95 %)" if bounded else "") + f"\nOmega / (1 + Omega): {shares}",
                 fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def rheology(rh: Any, s: dict[str, Any], path: Path) -> None:
    """The flowing layer's rheology from the measured stress (``StressRheology``; the data:
    rheology.csv): tau - tau_c against the shear rate with the direct fit, mu(I) with the local
    friction law, phi(I) with the dilatancy law."""
    m = rh.mu_I
    g, tau, inertial = np.array(m["shear_rate"]), np.array(m["tau"]), np.array(m["I"])
    fig, ax = plt.subplots(1, 3, figsize=(13, 4.2))
    d = rh.direct
    if d:
        ax[0].plot(g, tau - d["tau_c"], "ko", ms=3, label="measured")
        gg = np.linspace(0, g.max(), 100)
        ax[0].plot(gg, d["kappa"] * gg**2 + d["beta"] * gg, "r-",
                   label=f"$\\kappa$ {d['kappa']:.3g} $\\pm$ {d['kappa_err']:.2g}, "
                         f"$\\beta$ {d['beta']:.3g} $\\pm$ {d['beta_err']:.2g}")  # fmt: skip
        ax[0].legend(fontsize=7)
    ax[0].set_xlabel(r"$\dot\gamma$ [$1/\tau$]")
    ax[0].set_ylabel(r"$\tau - \tau_c$ [$mg/d^2$]")
    ii = np.linspace(0, inertial.max() * 1.05, 50)
    ax[1].plot(inertial, m["mu"], "ko", ms=3)
    f = rh.mu_I_fit
    if f:
        ax[1].plot(ii, f["mu_0"] + f["a"] * ii, "r-",
                   label=f"$\\mu_0$ {f['mu_0']:.3f} $\\pm$ {f['mu_0_err']:.3f}, "
                         f"a {f['a']:.3g} $\\pm$ {f['a_err']:.2g}")  # fmt: skip
        ax[1].axhline(math.tan(math.radians(s["theta"])), color="0.5", ls=":",
                      label=r"$\tan\theta$")  # fmt: skip
        ax[1].legend(fontsize=7)
    ax[1].set_xlabel("I")
    ax[1].set_ylabel(r"$\mu = \tau / \sigma_{zz}$")
    ax[2].plot(inertial, m["phi"], "ko", ms=3)
    f = rh.phi_I
    if f:
        ax[2].plot(ii, f["phi_0"] - f["b"] * ii, "r-",
                   label=f"$\\phi_0$ {f['phi_0']:.3f}, b {f['b']:.3g} $\\pm$ {f['b_err']:.2g}; "
                         f"b $I_{{max}}$ {f['contrast_max']:.3f}")  # fmt: skip
        ax[2].legend(fontsize=7)
    ax[2].set_xlabel("I")
    ax[2].set_ylabel(r"$\phi$")
    fig.suptitle(f"rheology of the flowing layer: theta = {s['theta']} deg, A = {s['A']}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def kinetic_energy(th: dict[str, np.ndarray], s: dict[str, Any], path: Path,
                   approach: Any = None) -> None:  # fmt: skip
    """Kinetic energy per grain against time, settling and flow, with the steady window and,
    where given, the approach fit (:class:`~chuteflow.analysis.ApproachFit`): its curve over
    the spans fitted and the extrapolated steady KE."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for phase, col in (("settle", "0.5"), ("flow", "C0")):
        sel = th["phase"] == phase
        ax.plot(th["time"][sel], th["ke_per_grain"][sel], color=col, label=phase)
    win = s.get("steady_window")
    if win:
        ax.axvspan(win[0], win[1], color="C1", alpha=0.2, label="averaging window")
    if approach is not None and approach.state in ("levelled", "approaching"):
        t0 = min(sp["t_from"] for sp in approach.per_span)
        t = np.linspace(t0, float(th["time"][-1]), 200)
        g = approach.gap
        ax.plot(t, approach.curve(t), "k--", lw=1,
                label=f"approach fit: gap {100 * g.value:.1f} $\\pm$ {100 * g.err:.1f} %")
        ax.axhline(approach.ke_inf.value, color="k", ls=":", lw=1,
                   label=f"extrapolated steady KE, T = {approach.relaxation_time.value:.0f} "
                   r"$\tau$")
        if np.isfinite(approach.wander):
            k, dk = approach.ke_inf.value, approach.wander * approach.ke_inf.value
            ax.axhspan(k - dk, k + dk, color="k", alpha=0.08, lw=0,
                       label=f"window means wander: $\\pm$ {100 * approach.wander:.1f} % "
                       f"({approach.wander_stretches} stretches)")
    ax.set_yscale("log")
    ax.set_xlabel(r"t [$\tau$]")
    ax.set_ylabel("KE per grain [m g d]")
    ax.set_title(f"regime: {s['regime']}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plug_history(hist: Any, s: dict[str, Any], path: Path) -> None:
    """The plug through time (``PlugHistory``): the velocity plug against eq. 11, and the top
    layer's volume fraction against the layer's below (the data: plug_history.csv)."""
    rows = hist.rows
    t = np.array([0.5 * (r["t_start"] + r["t_end"]) for r in rows])
    fig, ax = plt.subplots(2, 1, figsize=(6, 6), sharex=True)
    ax[0].plot(t, [r["plug_thickness_velocity"] for r in rows], "o-", ms=3, label="velocity plug")
    if s.get("plug_thickness_eq11"):
        ax[0].axhline(s["plug_thickness_eq11"], color="g", ls="-.", label="eq. 11")
    if np.isfinite(hist.growth_rate):
        rate = f"dw/dt = {hist.growth_rate:.3g} $\\pm$ {hist.growth_rate_err:.2g} d/tau"
        ax[0].axvspan(*hist.fit_window, color="C1", alpha=0.15, label=rate)
    ax[0].set_ylabel("w [d]")
    ax[0].legend(fontsize=7)
    ax[1].plot(t, [r["phi_top"] for r in rows], "o-", ms=3, color="C3", label="top layer")
    ax[1].plot(t, [r["phi_below"] for r in rows], "s-", ms=3, color="C0", label="layer below")
    ax[1].set_xlabel(r"t [$\tau$]")
    ax[1].set_ylabel(r"$\phi$")
    ax[1].legend(fontsize=7)
    fig.suptitle(f"A = {s['A']}, theta = {s['theta']} deg, {hist.block:g} tau blocks")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def lifetimes(edges: np.ndarray, counts: np.ndarray, s: dict[str, Any], path: Path,
              survival: Any = None) -> None:  # fmt: skip
    """Histogram of the closed contacts' durations, 0.01 tau bins (as the paper's Fig. 8), and
    beside it the survival of all contacts (``analysis.ContactSurvival``) where given."""
    fig, axes = plt.subplots(1, 2 if survival is not None else 1,
                             figsize=(11 if survival is not None else 6, 4), squeeze=False)
    ax = axes[0, 0]
    ax.bar(edges[:-1], counts, width=np.diff(edges), align="edge", color="C0")
    ax.set_yscale("log")
    ax.axvline(0.3, color="r", ls="--", lw=1, label=r"0.3 $\tau$")
    ax.set_xlabel(r"contact duration [$\tau$]")
    ax.set_ylabel("count")
    ax.set_title(f"A = {s['A']}, theta = {s['theta']} deg")
    ax.legend()
    if survival is not None:
        survival.plot(axes[0, 1])
        axes[0, 1].set_title(f"S(0.3 tau) = {survival.probe_value:.3f} +- "
                             f"{survival.probe_err:.3f} (closed only "
                             f"{survival.closed_fraction:.3f})", fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def ke_panels(runs: list[tuple[str, dict[str, np.ndarray], dict[str, Any]]],
              path: Path) -> None:  # fmt: skip
    """Small multiples: each run's KE per grain against flow time (linear axes, so that a
    flat window looks flat) with its averaging window shaded, its regime and the approach fit's
    gap in the title, and the extrapolated steady KE dotted.
    ``runs``: (name, thermo series, summary) per run."""
    n = max(len(runs), 1)
    ncol = min(n, 5)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.8 * ncol, 2.2 * nrow), squeeze=False)
    colors = {"steady": "C2", "unstable": "C3", "no_flow": "0.4", "levelled": "C2",
              "approaching": "C1", "no_approach": "C3"}  # regimes, or approach states
    for ax, (name, th, s) in zip(axes.flat, runs, strict=False):
        flow = th["phase"] == "flow"
        t = th["time"][flow]
        ax.plot(t, th["ke_per_grain"][flow], lw=0.8, color="C0")
        win = s.get("steady_window")
        reg = s.get("regime") or "?"
        if win:
            ax.axvspan(win[0], win[1], color=colors.get(reg, "C1"), alpha=0.25)
        start = s.get("start_from")
        a = s.get("approach") or {}
        gap = ""
        if a.get("gap") is not None:
            ax.axhline(a["ke_inf"], color="k", ls=":", lw=0.8)
            gap = f", gap {100 * a['gap']:+.0f} $\\pm$ {100 * a['gap_err']:.0f} %"
        ax.set_title(f"{name}\n{reg}" + (" (continued)" if start else "") + gap, fontsize=7,
                     color=colors.get(reg, "k"))  # fmt: skip
        ax.tick_params(labelsize=6)
        ax.set_ylim(bottom=0)
    for ax in list(axes.flat)[len(runs):]:
        ax.axis("off")
    fig.supxlabel(r"t [$\tau$]", fontsize=8)
    fig.supylabel("KE per grain [m g d]", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def snapshot(snap: dict[str, Any], s: dict[str, Any], p: Profile, path: Path) -> None:
    """A side view of the last state (``analyze.snapshot``: a slab through the box's middle
    in y), each grain a disc of diameter d coloured by its v_x, the base grey; beside it the
    same grains' v_x against height over the time-averaged profile, with the free surface and
    the plug: in a plug the grains move together, at one speed."""
    from matplotlib.collections import EllipseCollection

    flow = snap["base"] == 0
    q = _filled(p)
    vmax = max(float(np.nanmax(q.vx)) if q.vx.size else 0.0,
               float(np.percentile(snap["vx"][flow], 99)) if flow.any() else 0.0, 1e-9)
    ztop = float(snap["z"].max()) + 1.0
    zbot = float(snap["z"].min()) - 1.0
    width = float(np.clip(6.0 * snap["Lx"] / (ztop - zbot), 1.5, 12.0))
    fig, ax = plt.subplots(1, 2, figsize=(width + 4.5, 6.5),
                           gridspec_kw={"width_ratios": [width, 3.5]})  # fmt: skip
    xy = np.column_stack([snap["x"], snap["z"]])
    colours = plt.get_cmap("viridis")(np.clip(snap["vx"] / vmax, 0.0, 1.0))
    colours[~flow] = (0.6, 0.6, 0.6, 1.0)
    ones = np.ones(len(xy))
    discs = EllipseCollection(ones, ones, np.zeros(len(xy)), units="xy", offsets=xy,
                              offset_transform=ax[0].transData, facecolors=colours,
                              edgecolors="k",
                              linewidths=0.2 if len(xy) < 3000 else 0.0)  # fmt: skip
    ax[0].add_collection(discs)
    ax[0].set_xlim(-0.5, snap["Lx"] + 0.5)
    ax[0].set_aspect("equal", adjustable="box")
    ax[0].set_xlabel("x [d] (flow to the right)")
    ax[0].set_ylabel("z above base [d]")
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(0.0, vmax))
    fig.colorbar(sm, ax=ax[0], label=r"$v_x$ [$\sqrt{gd}$]", shrink=0.6)
    ax[1].plot(snap["vx"][flow], snap["z"][flow], ".", ms=2, color="0.5", alpha=0.6,
               label="these grains")  # fmt: skip
    ax[1].plot(q.vx, q.z, "C0-", lw=1.5, label="time-averaged profile")
    ax[1].set_xlabel(r"$v_x$ [$\sqrt{gd}$]")
    h, w = s.get("surface_height"), s.get("plug_thickness")
    for a in ax:
        if h is not None:
            a.axhline(h, color="k", lw=0.8, ls=":", label="free surface")
            if w is not None and w > 0:
                a.axhline(h - w, color="r", lw=1, ls="--", label="plug boundary")
    for a in ax:
        a.set_ylim(zbot, ztop)
    ax[1].legend(fontsize=7, loc="lower right")
    err = s.get("plug_thickness_err")
    plug = ("no plug measured" if w is None else f"plug {w:.2f}"
            + (f" +- {err:.2f}" if err is not None else "") + " d")
    fig.tight_layout()
    ax[0].apply_aspect()  # the side view's box at equal aspect; the profile beside it as tall
    p0, p1 = ax[0].get_position(), ax[1].get_position()
    ax[1].set_position((p1.x0, p0.y0, p1.width, p0.height))
    a = s.get("approach") or {}
    how = (f"; approach: {a['state']}, the window's KE {100 * a['gap']:+.1f} +- "
           f"{100 * a['gap_err']:.1f} % below its extrapolated steady value"
           if a.get("gap") is not None and a.get("gap_err") is not None else "")
    fig.suptitle(f"{snap['file']} (step {snap['step']}), a {snap['slab']:g} d slab in y: "
                 f"theta = {s.get('theta')} deg, A = {s.get('A')}, {plug}\nregime "
                 f"{s.get('regime')}{how}", fontsize=9,
                 y=p0.y1 + 0.01, va="bottom")  # fmt: skip
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def contact_clusters(c: dict[str, Any], s: dict[str, Any], path: Path) -> None:
    """Clusters of long-lived contacts: how many of each size per snapshot, and the fraction of
    each slab's grains that belong to one, against height."""
    fig, ax = plt.subplots(1, 2, figsize=(9, 4))
    ax[0].loglog(c["sizes"], c["per_snapshot"], "o")
    ax[0].set_xlabel("cluster size [grains]")
    ax[0].set_ylabel("clusters per snapshot")
    ax[0].set_title(f"contacts lasting >= {c['min_age']:g} tau; {c['snapshots']} snapshots",
                    fontsize=8)  # fmt: skip
    ax[1].plot(c["fraction_by_z"], c["z_mid"], "o-")
    h, w = s.get("surface_height"), s.get("plug_thickness")
    if h is not None and w is not None:
        ax[1].axhline(h - w, color="C3", ls="--", lw=0.8, label="plug boundary")
        ax[1].legend(fontsize=7)
    ax[1].set_xlabel("fraction of the slab's grains in a cluster")
    ax[1].set_ylabel("z above base [d]")
    fig.suptitle(f"A = {s.get('A')}, regime {s.get('regime')}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def contact_orientation(co: Any, s: dict[str, Any], path: Path) -> None:
    """How the flowing layer's contacts form and break (``analysis.ContactOrientation``): the
    densities of the normal's angle at birth and death, with the fabric's axes."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    co.plot(ax)
    lines = []
    for k in ("births", "deaths", "long_deaths"):
        angle, aniso, _ = co.axes[k]
        if math.isfinite(angle.value):
            lines.append(f"{k.replace('_', ' ')}: axis {angle.value:.0f} +- {angle.err:.1f} deg, "
                         f"anisotropy {aniso.value:.2f}")
    r = co.turning_ratio
    if math.isfinite(r.value):
        lines.append(f"turning / affine turning {r.value:.2f} +- {r.err:.2f}")
    ax.set_title("\n".join(lines), fontsize=7, loc="left")
    fig.suptitle(f"contacts of the flowing layer: A = {s.get('A')}, theta = {s.get('theta')}"
                 f" deg, regime {s.get('regime')}", fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def contact_fabric(fp: Any, s: dict[str, Any], path: Path) -> None:
    """The touching contacts' fabric against the contact stress (``analysis.FabricProfile``):
    their anisotropies and their axes against height."""
    fig, ax = plt.subplots(1, 2, figsize=(9, 4), sharey=True)
    fp.plot(ax[0])
    ok = fp.contacts >= 0.05 * fp.contacts.max()  # not the surface's few
    ax[1].plot(fp.axis[ok], fp.z[ok], "C0o-", ms=3, label="fabric's major axis")
    ax[1].plot(fp.stress_axis[ok], fp.z[ok], "C3s--", ms=3, label="most compressive stress")
    ax[1].axvline(135.0, color="0.6", lw=0.8, ls=":", label="compressive axis of simple shear")
    if math.isfinite(fp.layer[1]):
        ax[1].axhline(fp.layer[1], color="r", ls="--", lw=1)
    ax[1].set_xlabel("axis in the x-z plane [deg from the flow direction]")
    ax[1].legend(fontsize=7)
    sh = fp.share
    err = (s.get("contact_fabric") or {}).get("share_err")  # the summary's, widened
    err = err if isinstance(err, (int, float)) else sh.err
    text = (f"flowing layer: f = {fp.layer_anisotropy.value:.3f}, s = "
            f"{fp.layer_stress_ratio:.3f}, f / s = {sh.value:.3f} +- {err:.3f}"
            if math.isfinite(sh.value) else "")
    fig.suptitle(f"touching contacts: A = {s.get('A')}, theta = {s.get('theta')} deg, regime "
                 f"{s.get('regime')}\n{text}", fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def survival_by_height(sbh: Any, s: dict[str, Any], path: Path) -> None:
    """The bed's contacts by height (``analysis.SurvivalByHeight``): the share that
    outlast the probe, and the median lifetime beside 1/|dv_x/dz| scaled by the flowing layer's
    strain, each against height with the plug's edge."""
    fig, ax = plt.subplots(1, 2, figsize=(9, 4), sharey=True)
    sbh.plot(ax[0])
    ok = np.isfinite(sbh.median) & (sbh.n >= sbh.min_contacts)
    ax[1].errorbar(sbh.median[ok], sbh.z[ok], xerr=np.nan_to_num(sbh.median_err[ok]), fmt="o",
                   ms=3, capsize=2, label="median lifetime")  # fmt: skip
    gamma = sbh.strain_flowing.value
    if math.isfinite(gamma):  # over the bins the strain is the mean of
        f = sbh.flowing_bins
        ax[1].plot(gamma / sbh.shear_rate[f], sbh.z[f], "C1--",
                   label=rf"{gamma:.2g} / |$\dot\gamma$| (the flowing layer's strain)")
    if math.isfinite(sbh.plug_edge):
        ax[1].axhline(sbh.plug_edge, color="r", ls="--", lw=1)
        ax[1].axhline(sbh.surface_height, color="k", ls=":", lw=0.8)
    if ok.any():  # a short run's contacts may all outlast its sampling: no median
        ax[1].set_xscale("log")
        ticker = matplotlib.ticker
        ax[1].xaxis.set_major_locator(ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        ax[1].xaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax[1].xaxis.set_minor_formatter(ticker.NullFormatter())
        ax[1].legend(fontsize=7)
    else:
        ax[1].text(0.5, 0.5, "no median lifetime:\nthe contacts outlast the sampling",
                   transform=ax[1].transAxes, ha="center", fontsize=8)
    ax[1].set_xlabel(r"lifetime [$\tau$]")
    fig.suptitle(f"contacts over the bed: A = {s.get('A')}, theta = {s.get('theta')}"
                 f" deg, regime {s.get('regime')}", fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def local_rheology(lr: Any, runs: list[Any], path: Path) -> None:
    """The local law across runs (``rheology.LocalRheology``; the data: state_points.csv and
    plugs.csv): each run's I against Coh with the law's line mu = tan theta, mu against I with
    the law at fixed Coh, each point's I against the law's, the plugs, and phi's and mu's
    residuals about the laws against the height above the base (the base's layer)."""
    fig, ax = plt.subplots(3, 2, figsize=(11, 12.5))
    thetas = sorted({r.theta for r in runs})
    cmap = plt.get_cmap("viridis")
    colour = {t: cmap(k / max(len(thetas) - 1, 1)) for k, t in enumerate(thetas)}
    marks = "osD^v<>ph*"
    amark = {a: marks[k % len(marks)] for k, a in enumerate(sorted({r.A for r in runs}))}
    held = {q["run"] for q in lr.held_out}
    whole, runs = runs, [lr.in_law(r) for r in runs]
    for r in runs:
        c, m = colour[r.theta], amark[r.A]
        fill = c if r.name in held else "none"  # held-out runs filled: the law's prediction
        ax[0, 0].plot(r.coh, r.inertial, m, color=c, ms=4, mfc=fill,
                      label=f"{r.theta:g} deg, A {r.A:g}" + (
                          f", {r.surface_height:.0f} d, held out" if r.name in held
                          else ""))  # fmt: skip
        if r.A > 0:
            cc = np.linspace(0.8 * r.coh.min(), 1.3 * r.coh.max(), 80)  # its own range
            mu = np.full_like(cc, math.tan(math.radians(r.theta)))
            ax[0, 0].plot(cc, np.clip(lr.inertial_at(mu, cc), 0, None), "-", color=c, lw=0.8)
        ax[0, 1].plot(r.inertial, r.mu, m, color=c, ms=4, mfc=fill)
        i_law = lr.inertial_at(r.mu, r.coh)
        ax[1, 0].plot(r.surface_height - r.plug_thickness - r.z, r.inertial - i_law, m,
                      color=c, ms=4, mfc=fill)
    ax[0, 0].set_xlabel(r"Coh = $F_{max} / (d^2 \sigma_{zz})$")
    ax[0, 0].set_ylabel("I")
    ax[0, 0].legend(fontsize=6, ncol=2)
    ax[0, 0].set_title("each run: the line mu(I, Coh) = tan theta", fontsize=8)
    ii = np.linspace(0, max(float(r.inertial.max()) for r in runs) * 1.1, 50)
    cmax = max(float(r.coh.max()) for r in runs)
    for cval in np.unique(np.round(np.linspace(0, cmax, 4), 2)):
        shade = 0.3 + 0.7 * min(cval / max(cmax, 1e-9), 1.0)
        ax[0, 1].plot(ii, lr.mu(ii, np.full_like(ii, cval)), "k-", lw=0.8, alpha=shade,
                      label=f"law, Coh = {cval:g}")
    mus = np.concatenate([r.mu for r in runs])
    ax[0, 1].set_ylim(mus.min() - 0.05, mus.max() + 0.05)
    ax[0, 1].set_xlabel("I")
    ax[0, 1].set_ylabel(r"$\mu = \tau / \sigma_{zz}$")
    ax[0, 1].legend(fontsize=6)
    ax[0, 1].set_title("\n".join(textwrap.wrap("mu = " + law_text(lr.friction, ".3g"), 80)),
                       fontsize=7)
    ax[1, 0].axhline(0, color="0.5", lw=0.8)
    ax[1, 0].set_xlabel("depth below the plug's underside [d]")
    ax[1, 0].set_ylabel("I - I of the law")
    ax[1, 0].set_title("what the local law misses", fontsize=8)
    p = lr.per_run + lr.held_out
    k = np.arange(len(p))
    ax[1, 1].errorbar(k, [q["plug_thickness"] for q in p],
                      yerr=[q["plug_thickness_err"] for q in p], fmt="ko", ms=4,
                      label="measured")  # fmt: skip
    ax[1, 1].errorbar(k + 0.1, [q["plug_thickness_rheology"] for q in p],
                      yerr=[q["plug_thickness_rheology_err"] for q in p], fmt="rs", ms=4,
                      label="the law's shear rate, the measurement's rule")  # fmt: skip
    ax[1, 1].plot(k + 0.2, [q["plug_thickness_left_out"] for q in p], "b^", ms=4,
                  label="the same, law fitted without the run")
    ax[1, 1].errorbar(k + 0.3, [q["plug_thickness_yield"] for q in p],
                      yerr=[q["plug_thickness_yield_err"] for q in p], fmt="mD", ms=3,
                      mfc="none", label="the law's yield line (I = 0)")  # fmt: skip
    ax[1, 1].plot(k - 0.1, [q["plug_thickness_eq11"] for q in p], "gx", ms=5, label="eq. 11")
    depth = {r.name: r.surface_height for r in runs}
    ax[1, 1].set_xticks(k, [f"{q['theta']:g}/{q['A']:g}" + (
        "" if q["fitted"] else f" {depth[q['run']]:.0f}d*") for q in p], fontsize=7,
        rotation=45)  # fmt: skip
    ax[1, 1].set_xlabel("theta [deg] / A (*: held out, predicted)")
    ax[1, 1].set_ylabel("plug thickness w [d]")
    ax[1, 1].legend(fontsize=6)
    pts, bh = lr.points, lr.by_height
    for r in whole:
        at = np.array(pts["run"], object) == r.name
        z = np.array(pts["z"], float)[at]
        c, m = colour[r.theta], amark[r.A]
        fill = c if r.name in held else "none"
        for a, key in zip(ax[2], ("phi", "mu"), strict=True):
            res = np.array(pts[key], float)[at] - np.array(pts[key + "_fit"], float)[at]
            a.plot(z, res, m, color=c, ms=3, mfc=fill, alpha=0.6)
    for a, key, name in zip(ax[2], ("phi", "mu"), (r"$\phi$", r"$\mu$"), strict=True):
        a.errorbar(bh["z"], bh[f"{key}_offset"], yerr=bh[f"{key}_offset_err"], fmt="k-",
                   lw=1.2, capsize=2, label="fitted runs' mean")  # fmt: skip
        a.axhline(0, color="0.5", lw=0.8)
        if lr.base_layer > 0:
            a.axvspan(0, lr.base_layer, color="0.85", zorder=0, label="left out (base layer)")
        a.set_xlabel("height above the base [d]")
        a.set_ylabel(f"{name} - {name} of the law")
        a.legend(fontsize=6)
    ax[2, 0].set_title("is the packing local down to the base?", fontsize=8)
    ax[2, 1].set_title("and the friction?", fontsize=8)
    fig.suptitle(f"local rheology over {len(lr.per_run)} steady runs"
                 + (f", {len(held)} held out (filled)" if held else "")
                 + " (errors: jackknife over runs)", fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def velocity_from_law(lr: Any, runs: list[Any], path: Path) -> None:
    """Each run's measured velocity profile against the one the local law gives on its
    stress, integrated up from the measured velocity at its lowest state point
    (``rheology.LocalRheology.velocity``; the data: velocity_profiles.csv)."""
    ncol = min(len(runs), 4)
    nrow = -(-len(runs) // ncol)
    fig, ax = plt.subplots(nrow, ncol, figsize=(3.0 * ncol, 2.8 * nrow), squeeze=False,
                           sharey=True)  # fmt: skip
    info = {q["run"]: q for q in lr.per_run + lr.held_out}
    for a, r in zip(ax.flat, runs, strict=False):
        q = info[r.name]
        if r.profile_vx is not None:
            bed = r.inside  # the law's bins: no dilute top bin
            a.errorbar(r.profile_vx[bed], r.profile_z[bed], fmt="ko", ms=2.5, lw=0.6,
                       xerr=None if r.profile_vx_err is None else r.profile_vx_err[bed],
                       label="measured")  # fmt: skip
        zp, u = lr.velocity[r.name]
        a.plot(u, zp, "r-", lw=1.2, label="local law")
        a.axhline(r.surface_height - r.plug_thickness, color="0.6", ls=":", lw=0.8)
        what = "fitted" if q["fitted"] else "held out"
        a.set_title(f"{r.theta:g} deg, A {r.A:g}, {r.surface_height:.0f} d deep ({what})\n"
                    f"u_s off the law {100 * q['velocity_offset']:+.0f} +- "
                    f"{100 * q['velocity_offset_err']:.0f} %", fontsize=7)  # fmt: skip
        a.set_xlabel(r"$v_x$ [$\sqrt{g d}$]", fontsize=8)
    for a in ax[:, 0]:
        a.set_ylabel("z [d]")
    for a in list(ax.flat)[len(runs):]:
        a.set_visible(False)
    ax.flat[0].legend(fontsize=6)
    fig.suptitle("velocity profiles: measured and from the local law (dotted: the measured "
                 "plug's underside)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def replicates(rep: Any, path: Path) -> None:
    """The pooled factor by which each number's quoted error understates its scatter between
    realisations (``replicates.Replicates.plot``)."""
    fig, ax = plt.subplots(figsize=(7, 0.16 * len(rep.pooled) + 1.4))
    rep.plot(ax)
    groups = [f"{g}: {len(m)} runs" for g, m in rep.groups.items() if len(m) > 1]
    ax.set_title(textwrap.fill("; ".join(groups), 80), fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
