"""``chuteflow analyze``: from a run directory (or a profile CSV) to ``analysis/summary.json``,
the averaged profile as CSV, and figures."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from . import figures
from .analysis import (
    NO_FLOW_KE,
    ApproachFit,
    BagnoldFit,
    ContactOrientation,
    ContactSurvival,
    FabricProfile,
    JackknifeErrors,
    ModifiedBagnoldFit,
    OmegaRatio,
    PlugDensity,
    PlugFinder,
    PlugHistory,
    Profile,
    Regime,
    StressRheology,
    SurvivalByHeight,
    WindowScatter,
    average_windows,
    cohesion_number,
    flowing_thickness,
    kappa_resolved,
    momentum_balance,
    plug_eq11,
    scatter_over,
)
from .config import ConfigError, ContactConfig, from_dict, tomllib
from .constants import RHO_S, STEADY_TOL
from .files import atomic_write, atomic_write_text, read_csv, write_csv
from .io import dump_files, read_dump, read_thermo
from .measure import read_profiles
from .results import (
    JACKKNIFE_ERRORS,
    KEYS,
    PROBE_ERRORS,
    assign,
    clean,
    judged_at_end,
    leaves,
    lookup,
    omega_parts,
    units,
)


def regime_rule_text(tol: float, span: str) -> str:
    """The regime rule of :meth:`Regime.at_end` in words, with its thresholds."""
    pc = f"{100 * tol:g} %"
    return (f"over {span}: no_flow if KE/grain < {NO_FLOW_KE:g}; steady if the KE changes by "
            f"at most {pc} across it (settled: |change| + 2 err <= {pc}), unless the approach "
            "fit over the flow up to its end sees no level and the straight line over the "
            f"fit's longest span changes the KE by more than {pc} at 2 sigma (no_flow if "
            f"falling, unstable if rising); beyond {pc}, the approach fit decides: steady if "
            f"the KE levels off above {NO_FLOW_KE:g} at 2 sigma, no_flow if it extrapolates "
            "to arrest, and with no level determined the same straight line: no_flow or "
            f"unstable beyond {pc} at 2 sigma, else steady")


def approach_text(a: dict[str, Any] | None) -> str:
    """One line for people of an ``approach`` (:meth:`ApproachFit.to_dict`, or a row of
    :func:`steadiness`)."""
    if not a:
        return "approach: not fitted (no flow)"

    def known(k: str) -> bool:
        return a.get(k) is not None and math.isfinite(a[k])

    if not known("gap"):
        return f"approach: {a['state']}"
    lo, hi = a.get("gap_range") or (a["gap_lo"], a["gap_hi"])
    T = (f"relaxation time {a['relaxation_time']:.0f} +- {a['relaxation_time_err']:.0f} tau"
         if known("relaxation_time") else "no curvature resolved")  # fmt: skip
    wander = (f"; means over the window's length wander by {100 * a['wander']:.1f} % about the "
              f"fit ({a['wander_stretches']} stretches)" if known("wander") else "")
    return (f"approach: {a['state']}: the window's KE lies {100 * a['gap']:+.1f} +- "
            f"{100 * a['gap_err']:.1f} % ({100 * lo:+.1f} to {100 * hi:+.1f}) below the "
            f"extrapolated steady {a['ke_inf']:.3g} m g d per grain; {T}{wander}")


def plug_text(summary: dict[str, Any]) -> str:
    """The plug in one line for people: its thickness with its error, the edge's width, how it
    was found, and eq. 11's bound beside it."""
    w, h = summary.get("plug_thickness"), summary.get("surface_height")
    if w is None or h is None:
        return "plug: not measured"
    err, edge = summary.get("plug_thickness_err"), summary.get("plug_edge")
    how = {"volume_fraction_step": "the volume fraction's step",
           "shear_rate": "the shear rate under 10 % of its peak"}.get(
               str(summary.get("plug_method")), str(summary.get("plug_method")))
    eq11 = summary.get("plug_thickness_eq11")
    return (f"plug: the top {w:.2f}" + (f" +- {err:.2f}" if err is not None else "")
            + f" d of the {h:.1f} d bed ({how}"
            + (f"; its edge {edge:.1f} d wide" if edge is not None else "") + ")"
            + (f"; eq. 11: {eq11:.1f} d" if eq11 is not None else ""))


def omega_text(summary: dict[str, Any]) -> str:
    """Omega (eq. 14) at h/4, h/2, 3h/4 in one line for people: each value with its error, or,
    where kappa is 0 within its error, the one-sided 95 % bound (``omega_lower``); then the
    linear share Omega / (1 + Omega), which has a value either way (:func:`omega_parts`)."""
    if not summary.get("omega"):
        return "Omega: not measured"
    values, shares, bounded = omega_parts(summary)
    return (f"Omega: {values}" + (" (95 %; kappa is 0 within its error)" if bounded else "")
            + f"; Omega / (1 + Omega): {shares}")


def ke_text(summary: dict[str, Any]) -> str:
    """The window's mean KE per grain with its error, in one line."""
    rule = summary.get("regime_rule") or {}
    ke, err = rule.get("ke_per_grain"), rule.get("ke_per_grain_err")
    if ke is None:
        return "no KE over the window"
    return (f"KE per grain over the window {ke:.4g}" + (f" +- {err:.2g}" if err is not None
                                                        else "") + " m g d")  # fmt: skip


def errors_text(summary: dict[str, Any]) -> str:
    """One line for people: what the fitted numbers' errors of a run's summary include."""
    jk = summary.get("jackknife") or {}
    parts = ["the fit's own"]
    if jk.get("err"):
        parts.append(f"a jackknife over {jk['blocks']} blocks of the window")
    ws = summary.get("window_scatter") or {}
    n = ws.get("n", 0)
    if any(v is not None for v in (ws.get("sd") or {}).values()):
        parts.append(f"the scatter over {n} windows of this flow")
        tail = ""
    else:
        tail = (f"; the wander between windows is not in them (the flow held level for {n} "
                "window(s), 3 needed)" if ws else "")
    return "errors: the larger of " + ", ".join(parts) + tail


def summarize(p: Profile, theta: float, A: float, l: float, regime: Regime | None = None,
              regime_span: str = "the final 30 % of the flow time",
              ) -> tuple[dict[str, Any], dict[str, Any]]:  # fmt: skip
    """All the numbers of SPEC §7 for one averaged profile; returns (summary, analysis
    objects). ``regime_span`` says in the regime rule which span the regime was judged on.
    Every key of the summary is one of :data:`chuteflow.results.SCHEMA`."""
    plug = PlugFinder().compute(p)
    dens = PlugDensity().compute(p, plug.surface_height, plug.velocity_plug)
    H, w = plug.surface_height, plug.plug_thickness
    bag = BagnoldFit().compute(p, theta, H, weights_below=flowing_thickness(H, w))
    # h from the law's yield point unless the plug's interface was measured (a phi step).
    mod = ModifiedBagnoldFit(free_h=plug.method != "volume_fraction_step").compute(
        p, theta, w, H, start=bag)
    om = OmegaRatio().compute(mod)
    cc = ContactConfig(A=A, l=l)
    out: dict[str, Any] = {
        "regime": None if regime is None else regime.regime,
        "regime_rule": {
            **(regime.to_dict() if regime is not None else {}),
            "rule": regime_rule_text(regime.tol if regime is not None else STEADY_TOL,
                                     regime_span),
        },
        "theta": theta, "A": A, "l": l,
        **plug.to_dict(),
        "plug_density": dens.to_dict(),
        "plug_thickness_eq11": plug_eq11(A, l, theta) if A > 0 else 0.0,
        "bagnold": bag.to_dict(),
        "modified_bagnold": mod.to_dict(),
        **om.to_dict(),
        "flowing_thickness": mod.h,
        "bond_number": cc.peak_cohesive_force(),
        "units": units(),
    }  # fmt: skip
    objs: dict[str, Any] = {"plug": plug, "bagnold": bag, "modified_bagnold": mod, "omega": om}
    if p.tau is not None and p.szz is not None:
        rh = StressRheology().compute(p, mod.h, cc.peak_cohesive_force())
        out["stress_fit"] = rh.direct
        out["momentum_balance"] = momentum_balance(p, theta, plug.surface_height)
        out["mu_I"] = {k: rh.mu_I.get(k, []) for k in ("z", "I", "mu", "phi", "coh")}
        out["mu_I_fit"] = rh.mu_I_fit
        out["phi_I"] = rh.phi_I
        objs["rheology"] = rh
        base_szz = float(np.interp(1.0, p.z, p.szz))
        out["cohesion_number_at_base"] = (
            float(cohesion_number(cc.peak_cohesive_force(), base_szz)) if base_szz else None)
    if "fabric_windows" in p.extra:
        objs["fabric"] = FabricProfile().from_profile(p, w)
        out["contact_fabric"] = objs["fabric"].to_dict()
    return clean(out), objs


def _measurer(theta: float, A: float, l: float) -> Any:
    """Profile -> the :data:`JACKKNIFE_ERRORS` numbers, as :func:`summarize` measures them."""

    def measure(p: Profile) -> dict[str, Any]:
        s, _ = summarize(p, theta, A, l)
        return {k: lookup(s, k) for k in JACKKNIFE_ERRORS}

    return measure


def jackknife_errors(summary: dict[str, Any], prof: dict[str, np.ndarray], t_from: float,
                     t_to: float, base_top: float, theta: float, A: float, l: float
                     ) -> dict[str, Any]:  # fmt: skip
    """:class:`JackknifeErrors` of the :data:`JACKKNIFE_ERRORS` numbers over the windows
    ending in (t_from, t_to], each measured by :func:`summarize`; ``summary`` is that of the
    same windows (its numbers are the drift's whole-window values). Each error of ``summary``
    becomes the larger of its fit's and the jackknife's (in place); returns the summary's
    ``jackknife`` section, the fits' own errors kept in ``fit_err``."""

    jk = JackknifeErrors().compute(prof, t_from, base_top, _measurer(theta, A, l), t_to,
                                   whole={k: lookup(summary, k) for k in JACKKNIFE_ERRORS})
    out: dict[str, Any] = {"blocks": jk.blocks, "block_time": jk.block_time, "err": {},
                           "fit_err": {}, "drift": {}, "drift_err": {}}  # fmt: skip
    for key, (change, err) in jk.drift.items():
        out["drift"][key], out["drift_err"][key] = change, err
    for err_key, (was, err) in _widen_errors(summary, jk.errors).items():
        out["err"][err_key], out["fit_err"][err_key] = err, was
    return clean(out)


def _widen_errors(summary: dict[str, Any], errors: dict[str, float],
                  keys: dict[str, str] = JACKKNIFE_ERRORS) -> dict[str, tuple]:  # fmt: skip
    """Each error of ``summary`` in ``keys`` (number -> its error's key) becomes the larger of
    what it was and ``errors[number]`` where that is finite (in place); returns {error key:
    (was, given)}."""
    out = {}
    for key, err_key in keys.items():
        was, err = lookup(summary, err_key), errors.get(key, math.nan)
        if isinstance(was, (int, float)) and math.isfinite(err):
            assign(summary, err_key, max(was, err))
            out[err_key] = (was, err)
    return out


def window_scatter(summary: dict[str, Any], prof: dict[str, np.ndarray], approach: ApproachFit,
                   base_top: float, theta: float, A: float, l: float,
                   tol: float = STEADY_TOL) -> dict[str, Any]:  # fmt: skip
    """:class:`WindowScatter` of the :data:`JACKKNIFE_ERRORS` numbers: the window's and those of
    the earlier stretches of its length of the same levelled flow. Each error of ``summary``
    becomes the larger of what it was (fit, jackknife) and the numbers' scatter over the
    stretches, where there are enough (in place); returns the summary's ``window_scatter``.
    ``tol``: how close to the window's KE a stretch's must be (run.steady_tol)."""
    ws = WindowScatter(tol=tol).compute(prof, approach, base_top, _measurer(theta, A, l),
                                 {k: lookup(summary, k) for k in JACKKNIFE_ERRORS})
    _widen_errors(summary, ws.sd)
    return clean(ws.to_dict())


def _widen_ke_error(rule: dict[str, Any], approach: ApproachFit) -> None:
    """The regime window's mean KE error becomes the larger of its own (its blocks'
    correlation from the window alone), the approach fit's ``window_ke_err`` (that
    correlation from the longest span) and ``wander`` x the mean (window-length means
    scatter so about the approach: 4 or more stretches) where measured; in place. The
    approach's window is the regime's in a run analysed whole."""
    ke, err = rule.get("ke_per_grain"), rule.get("ke_per_grain_err")
    if not isinstance(ke, (int, float)):
        return
    given = [err if isinstance(err, (int, float)) else math.nan, approach.window_ke_err,
             approach.wander * abs(ke)]
    given = [g for g in given if math.isfinite(g)]
    if given:
        rule["ke_per_grain_err"] = max(given)


def settle_omega(summary: dict[str, Any], objs: dict[str, Any]) -> None:
    """Omega's bound, and which of Omega's values stand, once the errors are final (in place):
    ``omega_lower`` from the modified-Bagnold fit drawn with the summary's errors of kappa,
    beta and h (the larger of the fit's, the jackknife's and the windows'); where kappa is 0
    within that error (:func:`~chuteflow.analysis.kappa_resolved`) Omega, its error and the
    fit's ``linear_layer`` (2 beta^2 / (kappa c)) become None, the bound and the linear share
    standing for them; the same for the stress fit's Omega and its kappa."""
    mb = summary.get("modified_bagnold") or {}
    if mb and "omega" in objs:
        summary["omega_lower"] = clean(objs["omega"].lower_bound(
            objs["modified_bagnold"], tuple(mb.get(k, math.nan) for k in
                                            ("kappa_err", "beta_err", "h_err"))))  # fmt: skip
    sections = [(mb, summary)]
    if summary.get("stress_fit"):
        sections.append((summary["stress_fit"], summary["stress_fit"]))
    for fit, where in sections:
        if fit and not kappa_resolved(fit.get("kappa"), fit.get("kappa_err")):
            for name in ("omega", "omega_err"):
                if isinstance(where.get(name), dict):
                    where[name] = dict.fromkeys(where[name])
            for name in ("linear_layer", "linear_layer_err"):
                fit.pop(name, None)


def check_schema(summary: dict[str, Any]) -> None:
    """Refuse a summary with a key outside :data:`chuteflow.results.SCHEMA`."""
    unknown = [k for k in leaves(summary) if k not in KEYS]
    if unknown:
        raise KeyError(f"summary keys missing from chuteflow.results.SCHEMA: {unknown}")


def _write(outdir: Path, summary: dict[str, Any], p: Profile, objs: dict[str, Any],
           thermo: dict[str, np.ndarray] | None, theta: float) -> None:  # fmt: skip
    outdir.mkdir(parents=True, exist_ok=True)
    check_schema(summary)
    atomic_write_text(outdir / "summary.json", json.dumps(summary, indent=1))
    cols = {"z": p.z, "phi": p.phi, "vx": p.vx, "shear_rate": p.shear_rate()}
    if p.vx_err is not None:
        cols["vx_err"] = p.vx_err
    if p.tau is not None:
        cols["tau"] = p.tau
        cols["szz"] = p.szz
    write_csv(outdir / "profile_mean.csv", cols, fmt=".8g")
    figures.profiles(p, summary, objs, theta, outdir / "profiles.png")
    figures.fits(p, summary, objs, outdir / "fits.png")
    if "rheology" in objs and objs["rheology"].mu_I.get("z"):
        m = objs["rheology"].mu_I
        keys = ("z", "shear_rate", "tau", "szz", "I", "mu", "phi", "coh")
        write_csv(outdir / "rheology.csv", {k: m[k] for k in keys}, fmt=".8g")
        figures.rheology(objs["rheology"], summary, outdir / "rheology.png")
    if thermo is not None:
        figures.kinetic_energy(thermo, summary, outdir / "kinetic_energy.png",
                               objs.get("approach"))


def analyze_run(run_dir: str | Path, outdir: str | Path | None = None,
                window: tuple[float, float] | None = None) -> dict[str, Any]:  # fmt: skip
    """Analyse a chuteflow run directory; writes ``DIR/analysis`` and returns the summary.

    ``window = (t0, t1)`` [tau, the clock of ``thermo.csv``] averages the profile windows that
    end in (t0, t1] and judges the regime on that span; by default the regime's rule picks the
    final 30 % of the flow. A run still going can be analysed (its unfinished lines are left
    out); give ``outdir`` so that the run's own ``analysis`` is not overwritten."""
    d = Path(run_dir)
    for f in ("config.toml", "thermo.csv", "profiles.csv", "setup.json"):
        if not (d / f).exists():
            raise ConfigError(f"analyze: {d / f} is missing (is {d} a chuteflow run?)")
    cfg = from_dict(tomllib.loads((d / "config.toml").read_text()))
    setup = json.loads((d / "setup.json").read_text())
    base_top = setup["base_top"]
    th = read_thermo(d / "thermo.csv")
    flow = th["phase"] == "flow"
    try:
        prof = read_profiles(d / "profiles.csv")
    except ValueError as err:
        raise ConfigError(f"analyze: {err}") from None
    halt = _read_halt(d) if window is None else None
    tol = cfg.run.steady_tol
    if halt is not None and halt["regime"] == "steady":
        window = tuple(halt["window"])  # run.until = "steady": its window, judged as it ran
    fitted = None
    if window is None:
        tf, ef = th["time"][flow], th["ke_per_grain"][flow]
        final = Regime.compute(tf, ef, tol=tol).window  # the final 30 % of the flow time
        regime_span = "the final 30 % of the flow time"
        if halt is not None and halt.get("max_time_reached"):
            # Judged again, by today's rule, on the window it was judged on as it ran.
            regime = Regime.at_end(tf, ef, tuple(halt["window"]), tol)
            regime_span = ("the last average_time of a run.until = 'steady' run that reached "
                           "max_time")
        else:
            regime = Regime.at_end(tf, ef, final, tol)
            fitted = regime.approach  # on the whole flow and this window: the one needed below
        avg_window = final
        p = average_windows(prof, avg_window[0], base_top)
    else:
        t0, t1 = (float(v) for v in window)
        window = (t0, t1)
        where = f"analyze --window {t0:g} {t1:g}"
        if not t1 > t0:
            raise ConfigError(f"{where}: T1 must be greater than T0")
        try:
            p = average_windows(prof, t0, base_top, t_to=t1)
        except ValueError as err:
            raise ConfigError(f"{where}: {err}") from None
        span = flow & (th["time"] >= t0) & (th["time"] <= t1)
        if span.sum() < 3:
            raise ConfigError(f"{where}: under 3 rows of the flow's kinetic-energy series in it")
        upto = flow & (th["time"] <= t1)
        regime = Regime.at_end(th["time"][upto], th["ke_per_grain"][upto], window, tol)
        avg_window = window
        regime_span = ("the window of a run.until = 'steady' run (the span judged steady and "
                       "the lifetimes' span after it)" if halt is not None
                       else "the span given by --window")
    summary, objs = summarize(p, cfg.run.theta, cfg.contact.A, cfg.contact.l, regime,
                              regime_span)  # fmt: skip
    if halt is not None:  # the verdict the run stopped on (its rule_window is the whole span)
        summary["until"] = halt
        if not judged_at_end(summary):
            summary["regime"] = halt["regime"]
    t_from, t_to = (avg_window[0], math.inf) if window is None else window
    summary["jackknife"] = jackknife_errors(summary, prof, t_from, t_to, base_top,
                                            cfg.run.theta, cfg.contact.A, cfg.contact.l)
    approach = None
    if summary["regime"] in ("steady", "unstable") or regime.basis == "approach":
        approach = fitted or ApproachFit(tol=tol).compute(
            th["time"][flow], th["ke_per_grain"][flow], avg_window)
        summary["approach"] = clean(approach.to_dict())
        _widen_ke_error(summary["regime_rule"], approach)
        if approach.state in ("levelled", "approaching"):
            summary["window_scatter"] = window_scatter(summary, prof, approach, base_top,
                                                       cfg.run.theta, cfg.contact.A, cfg.contact.l,
                                                       tol)  # fmt: skip
    settle_omega(summary, objs)
    lt_path = d / "contact_lifetimes.csv"
    lt = read_csv(lt_path)[1] if lt_path.exists() else None
    w = objs["plug"].plug_thickness
    sections, found = contact_numbers(lt, bed_contacts(d / "contact_lifetimes_bed.csv"),
                                      base_top, p, w)  # fmt: skip
    summary.update(sections)
    lifetimes, survival = found.get("lifetimes"), found.get("survival")
    by_height, orientation = found.get("by_height"), found.get("orientation")
    if approach is not None and approach.state in ("levelled", "approaching") and lt is not None:
        probes = probe_scatter(d / "probes", summary, approach, lt, base_top, p, w, tol)
        if probes is not None:
            summary["lifetime_probes"] = probes
    fabric = objs.get("fabric")
    if fabric is None and (d / "contact_fabric.csv").exists():  # a run before 2026-12-23
        _, table = read_csv(d / "contact_fabric.csv")
        if table and table["block"].size:
            fabric = FabricProfile().compute(table, base_top, p, w)
            summary["contact_fabric"] = clean(fabric.to_dict())
    cl_path = d / "contact_clusters.csv"
    clusters = None
    if cl_path.exists():
        clusters = contact_clusters(cl_path, base_top, p, cfg.geometry.Lx * cfg.geometry.Ly)
        summary["contact_clusters"] = clean(clusters)
    if "start_from" in setup:  # a continuation: from which run, and that run's clock
        summary["start_from"] = {k: setup[k] for k in ("start_from", "start_time")}
    summary["averaged_windows"] = int(p.extra["n_windows"])
    summary["steady_window"] = list(regime.window)
    # Blocks of 10 tau, or a tenth of a shorter flow: at least three blocks in the regime's
    # window (its final 30 %) for the growth rate.
    span = float(prof["t_end"].max() - prof["t_start"].min())
    block = min(10.0, max(round(span / 10.0, 1), 0.1))
    hist = PlugHistory(block=block).compute(
        prof, base_top, regime.window[0], math.inf if window is None else regime.window[1])
    summary["plug_history"] = clean(hist.to_dict())
    out = Path(outdir) if outdir else d / "analysis"
    if approach is not None:
        objs["approach"] = approach
    _write(out, summary, p, objs, th, cfg.run.theta)
    write_profiles_netcdf(prof, base_top, out / "profiles.nc")
    if hist.rows:
        write_csv(out / "plug_history.csv", rows=hist.rows)
        figures.plug_history(hist, summary, out / "plug_history.png")
    if clusters is not None and clusters["n_clusters"]:
        write_csv(out / "contact_clusters_hist.csv",
                    {"size": clusters["sizes"], "per_snapshot": clusters["per_snapshot"]})
        figures.contact_clusters(clusters, summary, out / "contact_clusters.png")
    if by_height is not None:
        write_csv(out / "contact_survival_by_height.csv", rows=by_height.rows(), fmt=".6g",
                  comment=f"the bed's contacts by their midpoint's height when first seen: z "
                  f"[d above the base], n, S({by_height.probe:g} tau) and its error, the median "
                  "lifetime [tau] and its error, the mean |dv_x/dz| [1/tau] and the median's "
                  "strain (median x |dv_x/dz|)")  # fmt: skip
        figures.survival_by_height(by_height, summary, out / "contact_survival_by_height.png")
    if orientation is not None:
        write_csv(out / "contact_orientation.csv", rows=orientation.rows(), fmt=".6g",
                  comment="the flowing layer's contacts: the probability density [1/deg] of "
                  "the normal's angle in the x-z plane (from the flow direction towards +z, the "
                  "normal from the lower grain to the upper) when first seen (births) and when "
                  "last seen (deaths), of all and of those outlasting the layer's median "
                  f"lifetime {orientation.median:.4g} tau (long)")  # fmt: skip
        figures.contact_orientation(orientation, summary, out / "contact_orientation.png")
    if fabric is not None:
        per = "d^3" if objs.get("fabric") is fabric else "sample"
        write_csv(out / "contact_fabric.csv", rows=fabric.rows(), fmt=".6g",
                  comment="touching contacts by height: z [d above the base], contacts per "
                  f"{per}, the fabric's major axis [deg from the flow direction towards +z] "
                  "and anisotropy (l+ - l-)/(l+ + l-) in the x-z plane, and the contact "
                  "stress's most compressive axis [deg] and ratio (s1 - s2)/(s1 + s2) there")
        figures.contact_fabric(fabric, summary, out / "contact_fabric.png")
    snap = snapshot(d, base_top, cfg.geometry.Lx, cfg.geometry.Ly)
    if snap is not None:
        write_csv(out / "snapshot.csv", {k: snap[k] for k in SNAPSHOT_COLUMNS}, fmt=".6g",
                  comment=f"the grains drawn in snapshot.png: those of {snap['file']} (step "
                  f"{snap['step']}) whose centres lie in a slab {snap['slab']:g} d thick about "
                  "the box's mid-plane in y; x, y [d], z [d above the base], v_x, v_z "
                  "[sqrt(g d)], base (1: a frozen base grain)")  # fmt: skip
        figures.snapshot(snap, summary, p, out / "snapshot.png")
    if lifetimes is not None and lifetimes.size:
        edges = np.arange(0.0, max(float(lifetimes.max()), 0.01) + 0.01, 0.01)
        counts, _ = np.histogram(lifetimes - 1e-12, bins=edges)
        write_csv(out / "contact_lifetimes_hist.csv",
                    {"t_lo": edges[:-1], "t_hi": edges[1:], "count": counts.tolist()}, fmt=".4g")
        write_csv(out / "contact_survival.csv",
                  {"t": survival.times, "survival": survival.survival,
                   "survival_err": survival.survival_err}, fmt=".6g",
                  comment="Kaplan-Meier S(t) = share of the slab's contacts lasting longer than "
                  "t [tau], contacts still open at the end censored; survival_err: Greenwood")
        figures.lifetimes(edges, counts, summary, out / "contact_lifetimes.png", survival)
    return summary


def steadiness(source: str | Path, tol: float = STEADY_TOL,
               plot: str | Path | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """:class:`ApproachFit` on the KE series of a run directory (its flow phase, the window of
    its analysis where it has one) or of a CSV with columns ``time`` [tau] and
    ``ke_per_grain`` [m g d], and optionally ``member`` (one series each, as a sweep's
    ``ke_panels.csv``) and ``in_window`` (1 in the averaging window; default the last tenth).
    ``plot``: also draw every series with its window and extrapolated steady KE there (PNG).
    Each row also has the regime by the end-of-run rule on that window (:meth:`Regime.at_end`),
    for a series from another engine as for chuteflow's own."""
    import csv

    src = Path(source)
    series: dict[str, dict[str, list[float]]] = {}
    if src.is_dir():
        if not (src / "thermo.csv").exists():
            raise ConfigError(f"steadiness: {src / 'thermo.csv'} is missing (is {src} a "
                              "chuteflow run?)")  # fmt: skip
        th = read_thermo(src / "thermo.csv")
        flow = th["phase"] == "flow"
        f = src / "analysis" / "summary.json"
        win = json.loads(f.read_text()).get("steady_window") if f.exists() else None
        t = th["time"][flow]
        inw = (t >= win[0]) & (t <= win[1]) if win else np.zeros(t.size, bool)
        series[src.name] = {"time": list(t), "ke": list(th["ke_per_grain"][flow]),
                            "in": list(inw.astype(float))}  # fmt: skip
    else:
        try:
            with open(src, newline="") as fh:
                rows = list(csv.DictReader(fh))
        except OSError as err:
            raise ConfigError(f"steadiness: cannot read {src}: {err.strerror}") from None
        if not rows or not {"time", "ke_per_grain"} <= set(rows[0]):
            raise ConfigError(f"steadiness: {src} needs the columns time and ke_per_grain")
        for line, r in enumerate(rows, start=2):
            d = series.setdefault(r.get("member") or src.stem, {"time": [], "ke": [], "in": []})
            try:
                d["time"].append(float(r["time"]))
                d["ke"].append(float(r["ke_per_grain"]))
                d["in"].append(float(r.get("in_window") or 0))
            except ValueError:
                raise ConfigError(f"steadiness: {src}, line {line}: not a number") from None
    out, panels = [], []
    for name, d in series.items():
        t, e, inw = (np.asarray(d[k], float) for k in ("time", "ke", "in"))
        win = (float(t[inw > 0].min()), float(t[inw > 0].max())) if (inw > 0).any() else None
        a = ApproachFit(tol=tol).compute(t, e, win)
        reg = Regime.at_end(t, e, a.window, tol)
        panels.append((name, {"phase": np.full(t.size, "flow"), "time": t, "ke_per_grain": e},
                       {"regime": a.state, "steady_window": list(a.window),
                        "approach": clean(a.to_dict())}))  # fmt: skip
        out.append({"member": name, "state": a.state, **a.gap.items("gap"),
                    "gap_lo": a.gap_range[0], "gap_hi": a.gap_range[1],
                    **a.ke_inf.items("ke_inf"), **a.relaxation_time.items("relaxation_time"),
                    "wander": a.wander, "wander_stretches": a.wander_stretches,
                    "window_t0": a.window[0], "window_t1": a.window[1],
                    "regime": reg.regime, "regime_basis": reg.basis,
                    "regime_reason": reg.reason()})  # fmt: skip
    if plot is not None and panels:
        figures.ke_panels(panels, Path(plot))
    return out


def write_profiles_netcdf(prof: dict[str, np.ndarray], base_top: float, path: Path) -> None:
    """Every profile window of ``profiles.csv`` as NetCDF (xarray, the scipy engine: NetCDF 3),
    atomically: each column a variable over (window, z) with its unit, t_start, t_end and
    samples over window; z is the bin centre from the bottom of the base [d], the base top an
    attribute. For tools that read NetCDF (ncview, xarray, Panoply); the dumps stay for OVITO and
    ParaView."""
    import xarray as xr

    from .measure import PROFILE_UNITS

    wins = np.unique(prof["window"])
    first = prof["window"] == wins[0]
    nz = int(first.sum())
    per_window = ("t_start", "t_end", "samples")
    shape = (wins.size, nz)
    data = {k: (("window", "z"), v.reshape(shape), {"units": PROFILE_UNITS.get(k, "")})
            for k, v in prof.items() if k not in ("window", "z", *per_window)}  # fmt: skip
    coords = {"window": ("window", wins.astype(np.int64)),
              "z": ("z", prof["z"][first], {"units": "d", "long_name": "bin centre above the "
                                            "bottom of the base"}),
              **{k: ("window", prof[k].reshape(shape)[:, 0], {"units": PROFILE_UNITS[k]})
                 for k in per_window}}  # fmt: skip
    ds = xr.Dataset(data, coords=coords, attrs={
        "title": "chuteflow profiles: time-averaged windows (SPEC §6)", "base_top": base_top,
        "conventions": "stress: eq. 8, compression positive; s?? = kinetic + contact"})
    raw = ds.to_netcdf(engine="scipy")
    atomic_write(path, lambda fh: fh.write(bytes(raw)), binary=True)


def contact_numbers(lt: dict[str, np.ndarray] | None, bed: dict[str, np.ndarray] | None,
                    base_top: float, p: Profile,
                    plug_thickness: float) -> tuple[dict[str, Any], dict[str, Any]]:  # fmt: skip
    """The contact numbers of one span's contacts, ``lt`` the slab's (``contact_lifetimes.csv``
    as columns) and ``bed`` the bed's (:func:`bed_contacts`), either None where missing: the
    summary's sections ``contact_lifetimes``, ``contact_survival_by_height`` and
    ``contact_orientation``, and the analyses (``survival``, ``lifetimes``: the closed
    durations, ``by_height``, ``orientation``)."""
    out: dict[str, Any] = {}
    found: dict[str, Any] = {}
    if lt is not None:
        still_open = lt["still_open"] == 1
        closed = found["lifetimes"] = lt["duration"][~still_open]
        # Runs before 2026-12-18 wrote no start times: Greenwood's errors only.
        survival = found["survival"] = ContactSurvival().compute(lt["duration"], still_open,
                                                                 lt.get("start"))  # fmt: skip
        out["contact_lifetimes"] = clean({
            "n_closed": int(closed.size), "n_open": int(still_open.sum()),
            "mean": float(closed.mean()) if closed.size else None,
            "n_longer_than_0.3tau": survival.closed_longer,
            "fraction_longer_than_0.3tau": survival.closed_fraction if closed.size else None,
            **(survival.to_dict() if survival.n_closed + survival.n_open else {}),
        })  # fmt: skip
    by_height = survival_by_height(bed, base_top, p, plug_thickness)
    if by_height is not None:
        found["by_height"] = by_height
        out["contact_survival_by_height"] = clean(by_height.to_dict())
    orientation = contact_orientation(bed, base_top, p, plug_thickness)
    if orientation is not None:
        found["orientation"] = orientation
        out["contact_orientation"] = clean(orientation.to_dict())
    return out, found


def probe_scatter(probes: Path, summary: dict[str, Any], approach: ApproachFit,
                  lt: dict[str, np.ndarray], base_top: float, p: Profile,
                  plug_thickness: float, tol: float = STEADY_TOL,
                  min_spans: int = 3) -> dict[str, Any] | None:  # fmt: skip
    """The contact numbers (:data:`chuteflow.results.PROBE_ERRORS`) of the run's lifetime
    probes (``probes/``: :class:`chuteflow.operations.LifetimeProbes`) that lie in the same
    levelled flow, the analogue of :func:`window_scatter` for the contacts: a probe counts
    where the approach fit's curve over its span lies within ``tol`` of its value over the
    averaging window, and where it ends before the window's own contacts (``lt``) begin. Each
    error of ``summary`` becomes the larger of what it was and the numbers' standard deviation
    over the window's contacts and the probes', where there are at least ``min_spans`` of
    them (in place); returns the summary's ``lifetime_probes`` (None without probes)."""
    files = sorted(probes.glob("contact_lifetimes.*.csv") if probes.is_dir() else [],
                   key=lambda f: int(f.name.split(".")[1]))  # fmt: skip
    if not files:
        return None
    begin = float(np.nanmin(lt["start"])) if lt["start"].size else math.inf
    rows = [{k: lookup(summary, k) for k in PROBE_ERRORS}]
    kept = []
    for f in files:
        k = int(f.name.split(".")[1])
        _, plt_ = read_csv(f)
        if not plt_["start"].size:
            continue
        a, b = float(np.nanmin(plt_["start"])), float(np.nanmax(plt_["start"]))
        if b >= begin - 1e-9 or not approach.holds_level(a, b, tol):
            continue
        bed = bed_contacts(probes / f"contact_lifetimes_bed.{k}.csv")
        sections, _ = contact_numbers(plt_, bed, base_top, p, plug_thickness)
        rows.append({key: lookup(sections, key) for key in PROBE_ERRORS})
        kept.append([k, a, b])
    _, sd = scatter_over(rows, PROBE_ERRORS, min_spans)
    _widen_errors(summary, sd, PROBE_ERRORS)
    return clean({"n": len(kept) + 1, "probes": kept, "sd": sd})


def bed_contacts(path: Path) -> dict[str, np.ndarray] | None:
    """``contact_lifetimes_bed.csv`` (the bed's contacts, written since 2026-12-18) as
    columns; None without the file or a contact in it."""
    if not path.exists():
        return None
    _, lt = read_csv(path)
    return lt if lt and lt["duration"].size else None


def survival_by_height(lt: dict[str, np.ndarray] | None, base_top: float, p: Profile,
                       plug_thickness: float) -> SurvivalByHeight | None:  # fmt: skip
    """What the bed's contacts (:func:`bed_contacts`) say by height, beside the window's
    profile; None without them."""
    if lt is None:
        return None
    return SurvivalByHeight().compute(lt["duration"], lt["still_open"] == 1,
                                      lt["z"] - base_top, lt["start"], p, plug_thickness)


def contact_orientation(lt: dict[str, np.ndarray] | None, base_top: float, p: Profile,
                        plug_thickness: float) -> ContactOrientation | None:  # fmt: skip
    """How the flowing layer's contacts form and break (the bed's contacts with normals,
    written since 2026-12-18); None without them."""
    if lt is None or "nx0" not in lt:
        return None
    births, deaths = (np.stack([lt[f"n{c}{w}"] for c in "xyz"], axis=1) for w in "01")
    return ContactOrientation().compute(lt["duration"], lt["still_open"] == 1,
                                        lt["z"] - base_top, births, deaths, lt["start"], p,
                                        plug_thickness, lt.get("pair"))  # fmt: skip


def contact_clusters(path: Path, base_top: float, p: Profile, area: float,
                     dz: float = 2.0) -> dict[str, Any]:  # fmt: skip
    """What ``contact_clusters.csv`` says: per snapshot, how many clusters of long-lived
    contacts and of what size (``sizes``, ``per_snapshot``), and where they sit: the fraction of
    the flowing grains of each ``dz``-slab (z from the base top) that belong to one."""
    head, cl = read_csv(path)
    meta = dict(kv.split("=") for kv in head.split("; ")[-1].split())
    snaps, grains = int(meta["snapshots"]), int(meta["grains"])
    size, z = cl["size"].astype(int), cl["z"] - base_top
    out: dict[str, Any] = {"snapshots": snaps, "grains": grains, "n_clusters": int(size.size),
                           "min_age": float(meta["min_age"]), "range": float(meta["range"])}
    if not snaps or not size.size:
        return out
    sizes, counts = np.unique(size, return_counts=True)
    edges = np.arange(0.0, float(p.z.max()) + dz, dz)
    in_cl, _ = np.histogram(z, bins=edges, weights=size)
    n_bin, _ = np.histogram(p.z, bins=edges, weights=p.phi * area * (p.z[1] - p.z[0]) * RHO_S)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(n_bin > 0.5, in_cl / snaps / n_bin, np.nan)
    out.update(
        sizes=sizes.tolist(), per_snapshot=(counts / snaps).tolist(),
        clusters_per_snapshot=size.size / snaps, mean_size=float(size.mean()),
        largest=int(size.max()), fraction_of_grains=float(size.sum() / snaps / grains),
        z_mid=(0.5 * (edges[1:] + edges[:-1])).tolist(), fraction_by_z=frac.tolist(),
        mean_height=float(np.average(z, weights=size)),
    )  # fmt: skip
    return out


SNAPSHOT_COLUMNS = ("x", "y", "z", "vx", "vz", "base")


def snapshot(run_dir: Path, base_top: float, Lx: float, Ly: float,
             slab: float = 2.0) -> dict[str, Any] | None:  # fmt: skip
    """The grains of a run's last state (``final.lammpstrj``, else the newest snapshot in
    ``dumps/`` that reads whole) whose centres lie within ``slab`` / 2 [d] of the box's
    mid-plane in y, for a side view: x, y in the box [d], z above the base [d], v_x, v_z
    [sqrt(g d)], base (1 for a frozen base grain), and the file's name and step. None where
    the run has no state file."""
    d = Path(run_dir)
    for path in [d / "final.lammpstrj", *dump_files(d)[::-1]]:
        try:
            g = read_dump(path)
            break
        except (OSError, ValueError, StopIteration):  # none, or one LAMMPS is still writing
            continue
    else:
        return None
    x, y = np.mod(g["x"], Lx), np.mod(g["y"], Ly)
    slab = min(slab, Ly)
    sel = np.abs(y - 0.5 * Ly) <= 0.5 * slab
    order = np.argsort(y[sel])  # drawn from the back (y = 0 side) to the front
    pick = np.flatnonzero(sel)[order]
    return {"x": x[pick], "y": y[pick], "z": g["z"][pick] - base_top, "vx": g["vx"][pick],
            "vz": g["vz"][pick], "base": (g["type"][pick] == 2).astype(int),
            "file": str(path.relative_to(d)), "step": int(g["step"]), "slab": float(slab),
            "Lx": float(Lx)}


def _read_halt(d: Path) -> dict[str, Any] | None:
    f = d / "halt.json"
    return json.loads(f.read_text()) if f.exists() else None


def _read_profile_csv(path: str | Path) -> dict[str, np.ndarray]:
    """The numeric columns of a profile CSV by name; a cell that is not a number is refused
    with its line and column (an empty cell is NaN)."""
    import csv

    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as err:
        raise ConfigError(f"--profile {path}: cannot read: {err.strerror}") from None
    if not rows:
        raise ConfigError(f"--profile {path}: empty file (need a header z,phi,vx and rows)")
    names = [h.strip() for h in rows[0]]
    cols: dict[str, list[float]] = {n: [] for n in names}
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(names):
            raise ConfigError(f"--profile {path}: line {line} has {len(row)} cells, the header "
                              f"{len(names)}")  # fmt: skip
        for n, cell in zip(names, row, strict=True):
            try:
                cols[n].append(float(cell) if cell.strip() else math.nan)
            except ValueError:
                raise ConfigError(f"--profile {path}: line {line}, column {n}: {cell!r} is not "
                                  "a number") from None
    return {n: np.asarray(v, float) for n, v in cols.items()}


def analyze_profile(csv: str | Path, theta: float, A: float, l: float,
                    outdir: str | Path) -> dict[str, Any]:  # fmt: skip
    """Analyse a profile from elsewhere: CSV with a header and at least ``z,phi,vx`` (z from the
    base, in d); optional ``vx_err``, ``tau`` (shear traction) and ``szz``."""
    get = _read_profile_csv(csv)
    missing = {"z", "phi", "vx"} - set(get)
    if missing:
        raise ConfigError(f"--profile {csv}: missing columns {sorted(missing)} (need z,phi,vx)")
    p = Profile(z=get["z"], phi=get["phi"], vx=get["vx"], vx_err=get.get("vx_err"),
                tau=get.get("tau"), szz=get.get("szz"))  # fmt: skip
    summary, objs = summarize(p, theta, A, l)
    settle_omega(summary, objs)
    _write(Path(outdir), summary, p, objs, None, theta)
    return summary
