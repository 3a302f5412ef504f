"""The paper's six claims (SPEC §8), each a small function of the members that returns its
verdict (held / partly held / not held / inconclusive), the numbers behind it and why it came
out so at this scale. Claims (i)-(v) read steady members only (a plug or a fit on a flow still
accelerating describes a transient); (vi), the phase diagram, reads every regime."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..analysis import plug_eq11
from ..analysis.base import normal_inverse
from .members import (
    HEIGHTS,
    Result,
    finite,
    group,
    lasting_share,
    mean_over_seeds,
    omega_bounds,
    omega_members,
    pm,
    spearman,
    steadiness,
    study,
    w_points,
)
from .plans import Plan

#: How many standard errors make a difference significant.
SIGNIFICANT = 2.0
#: The share of the series that must agree for a trend of Omega to hold.
MOST = 0.75
#: Flow time a member of this project's sizes needs to be steady from rest (SPEC §9, README).
STEADY_FLOW_TIME = 600.0
#: Grain-steps per second: 2 CPU cores (the quick job measured 14-15 M with its sampling, the
#: bare engine 22-25 M; rounded down for smaller beds) and one GPU (an estimate until
#: benchmarks/gpu_check.sh measures it on a GPU).
RATE_CPU, RATE_GPU_ESTIMATE = 1.0e7, 1.0e9


@dataclass
class Claim:
    """A claim, its verdict, our numbers, why at this scale, and the steady members it read."""

    claim: str
    verdict: str
    numbers: str
    context: str = ""
    steady_members: str = ""

    def to_dict(self) -> dict[str, str]:
        return asdict(self)


def what_it_takes(rs: list[Result]) -> str:
    """What would make a study's claim decidable: its members run to steady flow."""
    if not rs:
        return "no members of this study finished"
    gs = sum(r.m.config.geometry.n_flowing() * STEADY_FLOW_TIME / r.m.config.run.dt
             for r in rs)  # fmt: skip
    full = 125_000 * 1e7  # one paper-H300 member, 10^7 steps
    return (f"{len(rs)} members to ~{STEADY_FLOW_TIME:g} tau is {gs:.2g} grain-steps, "
            f"~{gs / RATE_CPU / 3600:.1f} h on 2 cores; at the paper's size one H = 300 member "
            f"(1.25e12 grain-steps) is ~{full / RATE_GPU_ESTIMATE / 60:.0f} GPU-minutes at an "
            f"estimated {RATE_GPU_ESTIMATE:.0e} grain-steps/s (an estimate, not a measurement)")


def _err_or_floor(p: tuple[float, float, float, int]) -> float:
    # A point's error, or a floor where it has none (one member, no fit error).
    return p[2] if finite(p[2]) and p[2] > 0 else max(0.5, 0.1 * abs(p[1]))


def _plug_context(rs: list[Result]) -> str:
    meth = [r.s.get("plug_method") for r in rs]
    sig = [(r.get("plug_density", "significance"), r.get("plug_density", "jump")) for r in rs]
    sig = [(s_, j) for s_, j in sig if s_ is not None and j is not None]
    dens = (f"; the top layer denser than the layer below at 3 sigma in "
            f"{sum(s_ > 3 for s_, _ in sig)} of {len(sig)}, jumps "
            f"{min(j for _, j in sig):+.4f} to {max(j for _, j in sig):+.4f} in phi (the "
            "paper's plug: ~4 %, about +0.023)") if sig else ""  # fmt: skip
    return (f"w from the shear-rate criterion in {meth.count('shear_rate')} of {len(meth)} "
            "members (the volume-fraction step was resolved in "
            f"{meth.count('volume_fraction_step')}){dens}")  # fmt: skip


def _omega_context(rs: list[Result]) -> str:
    tot = sum(1 for r in rs for h in HEIGHTS if r.get("omega", h) is not None)
    ok = sum(1 for r in rs for h in HEIGHTS if r.omega(h) is not None)
    lin = [r.m.name for r in rs if finite(k := r.get("modified_bagnold", "kappa"),
                                        e := r.get("modified_bagnold", "kappa_err"))
           and k < 2 * e]  # fmt: skip
    bounds = [f"{r.m.name} {b:.3g}" for r in rs if (b := r.omega_lower("h/2")) is not None]
    tail = (f"; kappa within 2 sigma of 0 in {len(lin)} members ({', '.join(lin)}): their "
            "flowing layer's stress is linear in the shear rate within its errors (a Bingham "
            "law), so Omega has a lower bound only" if lin else "")
    if bounds:
        tail += f"; Omega(h/2) above, at 95 %: {', '.join(bounds)}"
    # Moved: by more than SIGNIFICANT errors of the change and than Omega's own error (at
    # A = 0 Omega sits at its bound 0, and round-off "moves" it by 1e-13 at many sigma).
    drifts = [(r, d) for r in rs
              if r.omega("h/2") is not None and (d := r.law_drift()) is not None]  # fmt: skip
    moved = [f"{r.m.name} {d[0]:+.3g}+-{d[1]:.2g}" for r, d in drifts
             if abs(d[0]) > max(SIGNIFICANT * d[1], r.omega_err("h/2") or 0.0)]  # fmt: skip
    n_d = len(drifts)
    if n_d:
        tail += (f"; the law still moving within the window (Omega(h/2)'s change across it "
                 f"beyond {SIGNIFICANT:g} sigma and Omega's error) in {len(moved)} of {n_d}"
                 + (f": {', '.join(moved)}" if moved else ""))
    return f"Omega determined by the fit in {ok} of {tot} (member, height) cases{tail}"


def plug_grows_with_A(res: list[Result], every: list[Result], pl: Plan) -> Claim:
    """(i) w grows linearly with A (slope at SIGNIFICANT sigma) and stays below eq. 11."""
    name = "(i) w grows linearly with A and stays below eq. 11"
    a_rs = [r for r in study(every, "A") if r.theta == pl.ref_theta]
    w0 = [r.get("plug_thickness") for r in a_rs if r.A == 0 and r.get("plug_thickness")]
    zero = (f"; the A = 0 members show a low-shear top layer of {np.mean(w0):.1f} d too (a flow "
            "started from rest mobilises its top last)") if w0 else ""  # fmt: skip
    context = f"A study: {steadiness(a_rs)}. {_plug_context(a_rs)}{zero}."
    pts = [p for p in w_points(res, pl) if p[0] > 0 and finite(p[1])]
    l = study(res, "A")[0].m.config.contact.l if study(res, "A") else 0.01
    if len(pts) < 2:
        return Claim(name, "inconclusive", f"only {len(pts)} cohesive member(s) with a plug",
                     context)  # fmt: skip
    x = np.array([p[0] for p in pts])
    y = np.array([p[1] for p in pts])
    e = np.array([_err_or_floor(p) for p in pts])
    cf, cov = np.polyfit(np.r_[0.0, x], np.r_[0.0, y], 1, w=np.r_[1.0, 1 / e], cov="unscaled")
    slope, serr = float(cf[0]), float(math.sqrt(cov[0, 0]))
    eq = [plug_eq11(a, l, pl.ref_theta) for a in x]
    below = all(m <= q + SIGNIFICANT * s for m, q, s in zip(y, eq, e, strict=True))
    ratio = ", ".join(f"A={a:g}: w={m:.1f}+-{s:.1f} d vs eq.11 {q:.1f} d"
                      for a, m, s, q in zip(x, y, e, eq, strict=True))  # fmt: skip
    held = slope > SIGNIFICANT * serr and below
    context += _yield_context(a_rs, lambda r: r.A, "A")
    return Claim(name, "held" if held else "not held",
                 f"slope dw/dA = {slope:.0f} +- {serr:.0f} d (eq. 11: "
                 f"{plug_eq11(1.0, l, pl.ref_theta):.0f}); {ratio}", context)  # fmt: skip


def _yield_context(rs: list[Result], key, what: str) -> str:
    """The plug as the modified Bagnold law's yield point sees it, beside the threshold's w."""
    pts = [p for p in group([r for r in rs if r.steady], key, lambda r: r.yield_depth(),
                            lambda r: r.yield_depth_err()) if finite(p[1])]  # fmt: skip
    if not pts:
        return ""
    listed = ", ".join(f"{what}={p[0]:g}: {p[1]:.1f}+-{_err_or_floor(p):.1f}" for p in pts)
    return (f" The modified Bagnold law's yield point lies, below the surface [d]: {listed} "
            "(its fit to the whole profile; 0.5 d where it found none).")


def depth_slope(depth: Any, w: Any, err: Any) -> dict[str, Any]:
    """The plug thickness against the bed's depth: w = w_0 + s x depth by weighted least
    squares (``err`` the points' errors; the slope's error widened by sqrt(chi^2 / dof) where
    that exceeds 1), judged against s = 0 (w independent of depth, the paper's claim) and
    against w / depth at the shallowest bed (a plug that scales with the flow). A chi^2 about
    one mean cannot tell them apart where the errors are large; the slope says which one the
    numbers exclude. ``verdict``: "independent of depth" (0 within SIGNIFICANT sigma, the
    scaling not), "grows with depth" or "falls with depth" (0 beyond it), or "undecided"."""
    x, y, e = (np.asarray(a, float) for a in (depth, w, err))
    order = np.argsort(x)
    x, y, e = x[order], y[order], e[order]
    X = np.column_stack([np.ones_like(x), x]) / e[:, None]
    coef, *_ = np.linalg.lstsq(X, y / e, rcond=None)
    dof = x.size - 2
    chi2 = float(np.sum(((y - coef[0] - coef[1] * x) / e) ** 2))
    s = float(coef[1])
    s_err = math.sqrt(float(normal_inverse(X)[1, 1]) * max(chi2 / dof if dof > 0 else 1.0,
                                                            1.0))  # fmt: skip
    scaling = float(y[0] / x[0])
    flat = abs(s) <= SIGNIFICANT * s_err
    scaled = abs(s - scaling) <= SIGNIFICANT * s_err
    verdict = ("independent of depth" if flat and not scaled else "undecided" if flat
               else "grows with depth" if s > 0 else "falls with depth")  # fmt: skip
    return {"intercept": float(coef[0]), "slope": s, "slope_err": s_err, "chi2": chi2,
            "dof": dof, "scaling_slope": scaling, "verdict": verdict}


def plug_independent_of_H(res: list[Result], every: list[Result], pl: Plan) -> Claim:
    """(ii) w does not depend on H: the slope of w against the depth (:func:`depth_slope`) is 0
    within its errors and a plug proportional to the depth is excluded; "inconclusive" where
    the errors allow both."""
    name = "(ii) w does not depend on H"
    h_rs = study(every, "H")
    context = (f"H study: {steadiness(h_rs)}. {_plug_context(h_rs)}."
               + _yield_context(h_rs, lambda r: r.size, "H"))
    steady = study(res, "H")
    hp = [p for p in group(steady, lambda r: r.size, lambda r: r.get("plug_thickness"),
                           lambda r: r.get("plug_thickness_err")) if finite(p[1])]  # fmt: skip
    if len(hp) < 2:
        return Claim(name, "inconclusive", f"{len(hp)} bed height(s) with a plug", context)
    from scipy.stats import chi2 as chi2_dist

    # The depth is the free surface's height where measured (the nominal H includes the base
    # and the bed's dilation), the nominal H otherwise.
    depth = {p[0]: p[1] for p in group(steady, lambda r: r.size,
                                       lambda r: r.get("surface_height"))}  # fmt: skip
    x = np.array([depth[p[0]] if finite(depth.get(p[0])) else p[0] for p in hp])
    y = np.array([p[1] for p in hp])
    e = np.array([_err_or_floor(p) for p in hp])
    mean = float(np.sum(y / e**2) / np.sum(1 / e**2))
    chi2 = float(np.sum((y - mean) ** 2 / e**2))
    pval = float(chi2_dist.sf(chi2, len(y) - 1))
    f = depth_slope(x, y, e)
    verdict = {"independent of depth": "held", "undecided": "inconclusive"}.get(f["verdict"],
                                                                              "not held")
    return Claim(name, verdict,
                 "; ".join(f"H={p[0]:g}: w={p[1]:.1f}+-{p[2]:.1f} d" for p in hp)
                 + f"; dw/d(depth) = {f['slope']:+.3f} +- {f['slope_err']:.3f} against 0 and "
                 f"{f['scaling_slope']:.3f} (w proportional to the depth): {f['verdict']}; "
                 f"about one mean chi2 = {chi2:.1f} for {len(y) - 1} dof, p = {pval:.2g}",
                 context)  # fmt: skip


def _theta_terms(rs: list[Result]) -> str:
    """The two terms of Omega against theta at fixed A: the paper's reason for a fall (fewer
    long-lived contacts in a faster flow) acts on beta, while kappa changes with the flow's
    density; Omega = beta / (kappa gdot) mixes them."""
    out = []
    for a in sorted({r.A for r in rs if r.A > 0}):
        sel = [r for r in rs if r.A == a and r.omega("h/2") is not None]
        if len({r.theta for r in sel}) < 2:
            continue
        terms = []
        for what, key in (("beta", "beta"), ("kappa", "kappa")):
            pts = group(sel, lambda r: r.theta, lambda r, k=key: r.get("modified_bagnold", k),
                        lambda r, k=key: r.get("modified_bagnold", f"{k}_err"))  # fmt: skip
            if not all(finite(p[1]) for p in pts):
                continue
            terms.append(f"{what} " + ", ".join(f"{p[1]:.3g}+-{_err_or_floor(p):.2g}"
                                                for p in pts))  # fmt: skip
        so = group(sel, lambda r: r.theta, lambda r: r.get("stress_fit", "omega", "h/2"),
                   lambda r: r.get("stress_fit", "omega_err", "h/2"))  # fmt: skip
        if all(finite(p[1]) for p in so):
            terms.append("Omega(h/2) from the measured stress's fit " + ", ".join(
                f"{p[1]:.3g}+-{_err_or_floor(p):.2g}" for p in so))  # fmt: skip
        lt = group(sel, lambda r: r.theta, lambda r: lasting_share(r)[0],
                   lambda r: lasting_share(r)[1])
        if all(finite(p[1]) for p in lt):
            terms.append("contacts > 0.3 tau " + ", ".join(
                f"{p[1]:.2f}" + (f"+-{p[2]:.2g}" if finite(p[2]) else "") for p in lt))
        if not terms:
            continue
        ths = ", ".join(f"{p:g}" for p in sorted({r.theta for r in sel}))
        out.append(f"A={a:g}, theta {ths}: {'; '.join(terms)}")
    return (" The modified Bagnold law's terms against theta (Omega = beta / (kappa gdot)): "
            + " | ".join(out) + "." if out else "")


def _share_terms(rs: list[Result]) -> str:
    """Omega / (1 + Omega) at h/2 against A at each theta: in Omega's order, and with a value
    and an error also where kappa is 0 within its errors and Omega has a lower bound only."""
    out = []
    for th in sorted({r.theta for r in rs}):
        pts = [p for p in group([r for r in rs if r.theta == th], lambda r: r.A,
                                lambda r: r.get("linear_share", "h/2"),
                                lambda r: r.get("linear_share_err", "h/2")) if finite(p[1])]
        if len(pts) >= 2:
            out.append(f"theta {th:g}: " + ", ".join(
                f"A={p[0]:g} {p[1]:.3g}" + (f"+-{p[2]:.2g}" if finite(p[2]) else "")
                for p in pts))  # fmt: skip
    return (" Omega / (1 + Omega) at h/2, the linear term's share of the stress (1: a Bingham "
            "layer), against A: " + " | ".join(out) + "." if out else "")


def omega_trends(res: list[Result], every: list[Result], pl: Plan) -> Claim:
    """(iii) Omega grows with A and with height, and falls with theta: each in at least MOST of
    the series that can show it."""
    name = ("(iii) Omega grows with A and with height in the flowing layer, and falls with "
            "theta")
    om_all = omega_members(every)
    context = (f"A and theta studies: {steadiness(om_all)}. {_omega_context(om_all)}"
               + ("; a developing flow's profile is not the steady constitutive one, so Omega "
                  "of a member not steady describes a transient." if any(not r.steady
                                                                         for r in om_all)
                  else "."))  # fmt: skip
    rs = omega_members(res)
    context += _theta_terms(rs) + _share_terms(rs)
    with_a, with_h, with_th = [], [], []
    bounded = []  # (theta, height, A) whose lower bound lies above every value at smaller A
    for th in sorted({r.theta for r in rs}):
        for hk in HEIGHTS:
            sel = [r for r in rs if r.theta == th]
            pts = [p for p in group(sel, lambda r: r.A, lambda r, hk=hk: r.omega(hk))
                   if finite(p[1])]  # fmt: skip
            # An A whose Omega is bounded below only keeps its rank where the bound lies above
            # every value, all at smaller A: the true value is higher still. One such point
            # per series (two bounds have no known order).
            top = max((p[0] for p in pts), default=math.inf)
            for a, lo, _, _ in omega_bounds(sel, lambda r: r.A, hk):
                if a > top and lo > max(p[1] for p in pts):
                    pts = pts + [(a, lo, math.nan, 1)]
                    bounded.append((th, hk, a))
                    break
            if len(pts) >= 2:
                with_a.append(spearman([p[0] for p in pts], [p[1] for p in pts]))
    for r in rs:
        o = [r.omega(hk) for hk in HEIGHTS]
        if finite(*o):
            with_h.append(o[0] < o[1] < o[2])
    th_sig = []  # (Omega at the shallowest theta - at the steepest) / its error
    for a in sorted({r.A for r in rs}):
        for hk in HEIGHTS:
            pts = [p for p in group([r for r in rs if r.A == a], lambda r: r.theta,
                                    lambda r, hk=hk: r.omega(hk),
                                    lambda r, hk=hk: r.omega_err(hk)) if finite(p[1])]
            if len(pts) >= 2:
                with_th.append(spearman([p[0] for p in pts], [p[1] for p in pts]))
                e = math.hypot(_err_or_floor(pts[0]), _err_or_floor(pts[-1]))
                th_sig.append((pts[0][1] - pts[-1][1]) / e)
    parts, ok = [], []
    if with_a:
        f = float(np.mean([w > 0 for w in with_a if math.isfinite(w)] or [0]))
        via = (f"; {len(bounded)} of their points are lower bounds above every value at "
               "smaller A" if bounded else "")
        parts.append(f"Omega rises with A in {100 * f:.0f} % of the {len(with_a)} (theta, height) "
                     f"series (Spearman rho: {', '.join(f'{w:.2f}' for w in with_a)}{via})")
        ok.append(f >= MOST)
    if with_h:
        parts.append(f"Omega(h/4) < Omega(h/2) < Omega(3h/4) in {sum(with_h)} of {len(with_h)} "
                     "members (the law's form makes it so wherever beta > 0: gdot falls with "
                     "height)")
        ok.append(float(np.mean(with_h)) >= MOST)
    if with_th:
        f = float(np.mean([w < 0 for w in with_th if math.isfinite(w)] or [0]))
        sig = sum(z > SIGNIFICANT for z in th_sig)
        parts.append(f"Omega falls with theta in {100 * f:.0f} % of the {len(with_th)} "
                     f"(A, height) series (Spearman rho: "
                     f"{', '.join(f'{w:.2f}' for w in with_th)}; shallowest minus steepest: "
                     f"{', '.join(f'{z:+.1f}' for z in th_sig)} sigma, {sig} beyond "
                     f"{SIGNIFICANT:g})")  # fmt: skip
        ok.append(f >= MOST)
    for got, what in ((with_a, "A"), (with_h, "height"), (with_th, "theta")):
        if not got:
            parts.append(f"no determined Omega values to compare in {what}")
    verdict = ("inconclusive" if not ok else "held" if all(ok) and len(ok) == 3 else
               "partly held" if any(ok) else "not held")  # fmt: skip
    return Claim(name, verdict, "; ".join(parts) or "no Omega values", context)


def omega_falls_with_kn(res: list[Result], every: list[Result], pl: Plan) -> Claim:
    """(iv) Omega falls with kn at A = 0: a negative rank correlation and a fall larger than
    SIGNIFICANT sigma."""
    name = "(iv) Omega falls with kn at A = 0"
    kn_rs = study(every, "kn")
    context = f"kn study: {steadiness(kn_rs)}. {_omega_context(kn_rs)}."
    kp = [p for p in group(study(res, "kn"), lambda r: r.kn, lambda r: r.omega("h/2"),
                           lambda r: r.omega_err("h/2")) if finite(p[1])]  # fmt: skip
    if len(kp) < 2:
        return Claim(name, "inconclusive", f"{len(kp)} stiffness(es) with an Omega", context)
    rho = spearman([p[0] for p in kp], [p[1] for p in kp])
    err = [p[2] if finite(p[2]) else math.inf for p in kp]
    # A fall counts only where it is larger than its errors: Omega at the bound 0 (no linear
    # term, Bagnold) at every kn shows no dependence on kn.
    fall = kp[0][1] - kp[-1][1] > SIGNIFICANT * math.hypot(err[0], err[-1])
    zero = all(abs(p[1]) <= SIGNIFICANT * e for p, e in zip(kp, err, strict=True))
    return Claim(name, "held" if rho < 0 and fall else "not held",
                 "; ".join(f"kn={p[0]:.3g}: Omega(h/2)={p[1]:.2g} +- {e:.2g}"
                           for p, e in zip(kp, err, strict=True))
                 + f"; Spearman rho = {rho:.2f}"
                 + (f"; Omega is 0 within {SIGNIFICANT:g} sigma at every kn: the fit finds no "
                    "linear term at A = 0 (Bagnold scaling holds)" if zero else ""),
                 context)  # fmt: skip


def long_contacts_with_cohesion(res: list[Result], every: list[Result], pl: Plan) -> Claim:
    """(v) More contacts longer than 0.3 tau at the strongest cohesion than at the weakest, by
    more than SIGNIFICANT sigma."""
    name = "(v) more contacts longer than 0.3 tau with cohesion than at A = 0"
    a_rs = [r for r in study(every, "A") if r.theta == pl.ref_theta]
    lt = [int(r.get("contact_lifetimes", "n_closed") or 0) for r in a_rs]
    o = a_rs[0].m.config.output if a_rs else None
    when = ("the run.lifetime_time after the steady verdict (or the last one before max_time)"
            if a_rs and a_rs[0].m.config.run.until == "steady" else "the last lifetime_time")
    context = (f"contacts (centres within 1.01 d) sampled every {o.lifetime_every} steps over "
               f"{o.lifetime_time:g} tau, {when}, in the slab 20-40 % of the bed; closed "
               f"contacts per member {min(lt)}-{max(lt)}." if o and lt
               else "no lifetime data.")  # fmt: skip
    la = [r for r in study(res, "A") if r.theta == pl.ref_theta]
    if not la or len({r.A for r in la}) < 2:
        return Claim(name, "inconclusive", "no lifetime data", context)
    lo_a, hi_a = min(r.A for r in la), max(r.A for r in la)

    surv = all(r.get("contact_lifetimes", "survival_0.3tau") is not None for r in la)

    def frac(a: float) -> tuple[float, float, int]:
        sel = [r for r in la if r.A == a]
        if surv:  # the share of all contacts, open ones censored, with its error
            return mean_over_seeds(
                [r.get("contact_lifetimes", "survival_0.3tau") for r in sel],
                [r.get("contact_lifetimes", "survival_0.3tau_err") for r in sel])
        return mean_over_seeds([r.get("contact_lifetimes", "fraction_longer_than_0.3tau")
                                for r in sel], [None] * len(sel))  # fmt: skip

    f0, f1 = frac(lo_a), frac(hi_a)
    e = math.hypot(f0[1] if finite(f0[1]) else 0.0, f1[1] if finite(f1[1]) else 0.0)
    held = finite(f0[0], f1[0]) and f1[0] > f0[0] + SIGNIFICANT * e
    what = ("share of contacts lasting > 0.3 tau (Kaplan-Meier, open ones censored)" if surv
            else "closed contacts' fraction > 0.3 tau (no errors: summaries without the "
            "survival; `chuteflow paper --report-only --reanalyze` adds it)")
    return Claim(name, "held" if held else ("inconclusive" if not finite(f0[0], f1[0])
                                            else "not held"),
                 f"{what}: A={lo_a:g}: {pm(*f0[:2])}; A={hi_a:g}: {pm(*f1[:2])} "
                 f"(ratio {f1[0] / f0[0] if f0[0] else math.inf:.2g})", context)  # fmt: skip


def phase_boundaries(res: list[Result], every: list[Result], pl: Plan) -> Claim:
    """(vi) No flow at small theta / large A, unstable at large theta / small A, steady
    between: the regimes ordered monotonically in theta and A (every regime counts)."""
    ph = study(every, "phase")
    context = f"phase study, from rest: {steadiness(ph)}; " + (
        "each member ran until its regime was known: no_flow once the KE per grain fell "
        "below 1e-4, steady once flat at 2 sigma over average_time, unstable when plainly "
        "running away (`analysis.RUNAWAY_RULE`); at max_time the end-of-run rule "
        "(`analysis.END_RULE`) read the last average_time against the whole flow."
        if ph and all(r.m.config.run.until == "steady" for r in ph) else
        "the regime rule reads the kinetic energy over the last 30 % of the run, so a short "
        "run calls a slowly accelerating flow unstable and a slowly decaying one no flow.")
    rank = {"no_flow": 0, "steady": 1, "unstable": 2}
    grid = {(r.theta, r.A): r.s.get("regime") for r in ph if r.s.get("regime") in rank}
    if not grid:
        return Claim("(vi) phase boundaries", "inconclusive", "no phase-diagram members finished",
                     context)  # fmt: skip
    ths, As = sorted({k[0] for k in grid}), sorted({k[1] for k in grid})
    mono = True
    for th in ths:
        seq = [rank[grid[(th, a)]] for a in As if (th, a) in grid]
        mono &= all(b <= a for a, b in itertools.pairwise(seq))
    for a in As:
        seq = [rank[grid[(th, a)]] for th in ths if (th, a) in grid]
        mono &= all(b >= a for a, b in itertools.pairwise(seq))
    table = "; ".join(f"theta={th:g}: " + ", ".join(f"A={a:g} {grid.get((th, a), '-')}"
                                                   for a in As) for th in ths)  # fmt: skip
    seen = sorted({grid[k] for k in grid}, key=rank.get)
    return Claim("(vi) no flow at small theta / large A, unstable at large theta / small A, "
                 "steady between",
                 "inconclusive" if len(seen) < 2 else
                 "held" if mono and len(seen) == 3 else "partly held" if mono else "not held",
                 f"regimes seen: {', '.join(seen)}; ordering "
                 f"{'monotone' if mono else 'not monotone'} in theta and A; " + table,
                 context)  # fmt: skip


#: The claims in the paper's order, each with the studies whose members it reads (None: every
#: regime of the phase study counts, steady or not).
CLAIMS: tuple[tuple[Callable[[list[Result], list[Result], Plan], Claim], tuple[str, ...] | None],
              ...] = (
    (plug_grows_with_A, ("A",)),
    (plug_independent_of_H, ("H",)),
    (omega_trends, ("A", "theta")),
    (omega_falls_with_kn, ("kn",)),
    (long_contacts_with_cohesion, ("A",)),
    (phase_boundaries, None),
)  # fmt: skip


def claims(res: list[Result], pl: Plan) -> list[Claim]:
    """The six claims with their verdicts, numbers, context and the steady members they rest
    on; an inconclusive claim says what would decide it."""
    steady = [r for r in res if r.steady]
    out = []
    for fn, studies in CLAIMS:
        if studies is None:
            c = fn(res, res, pl)
            ph = study(res, "phase")
            c.steady_members = (f"{sum(r.steady for r in ph)} of {len(ph)} (every regime "
                                "counts here)")  # fmt: skip
        else:
            c = fn(steady, res, pl)
            rs = [r for r in res if r.s and any(x in r.m.studies for x in studies)]
            n_st = sum(r.steady for r in rs)
            c.steady_members = f"{n_st} of {len(rs)}"
            if c.verdict == "inconclusive" and n_st < len(rs):
                c.numbers += (f"; rests on {n_st} steady of {len(rs)} members; to decide it: "
                              + what_it_takes([r for r in rs if not r.steady]))  # fmt: skip
        out.append(c)
    return out
