"""One schema for every number a run's analysis gives (``summary.json``), the columns of a
sweep's table (``sweep.csv``) and what the paper's report reads: each key once, with its unit
and meaning. Fitted numbers travel as :class:`Fitted` (a value that always carries its error)
and are written as ``name`` and ``name_err`` side by side."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Fitted:
    """A fitted number and its standard error (the same unit)."""

    value: float
    err: float

    def __float__(self) -> float:
        return float(self.value)

    @property
    def known(self) -> bool:
        """Both finite and the error below the value's size (a fit that determined it)."""
        return math.isfinite(self.value) and math.isfinite(self.err) and \
            self.err < abs(self.value)  # fmt: skip

    def items(self, name: str) -> dict[str, float]:
        """``{name: value, name_err: err}``, the form every output uses."""
        return {name: float(self.value), f"{name}_err": float(self.err)}


NAN = Fitted(math.nan, math.nan)


def law_text(law: dict[str, Fitted], fmt: str = ".4g") -> str:
    """A fitted law, term name -> coefficient ("1" the constant), as "(c +- e) + (c +- e) I
    + ...", its terms in order."""
    return " + ".join(f"({v.value:{fmt}} +- {v.err:.2g})" + ("" if t == "1" else f" {t}")
                      for t, v in law.items())  # fmt: skip


def pm_text(value: float, err: float | None, fmt: str = ".3g") -> str:
    """``value +- err`` for people; a value under a thousandth of its error (a fit held at
    its bound, kappa = 1e-8 +- 10) reads 0."""
    if err is not None and math.isfinite(err) and abs(value) < 1e-3 * err:
        value = 0.0
    return f"{value:{fmt}}" + (f" +- {err:.2g}" if err is not None else "")


def omega_parts(summary: dict[str, Any]) -> tuple[str, str, bool]:
    """Omega (eq. 14) at each height of a run's summary, each value with its error or, where
    kappa is 0 within its error (the value None), its one-sided 95 % bound ``omega_lower``;
    the linear share Omega / (1 + Omega) at the same heights; and whether every height has
    only its bound."""
    om = summary.get("omega") or {}
    err, low, share, share_err = ((summary.get(k) or {}) for k in (
        "omega_err", "omega_lower", "linear_share", "linear_share_err"))

    def one(h: str) -> str:
        if om.get(h) is not None:
            return f"{h} {pm_text(om[h], err.get(h))}"
        return f"{h} > {low[h]:.3g}" if low.get(h) is not None else f"{h} not measured"

    bounded = bool(om) and all(om.get(h) is None for h in om) and any(
        low.get(h) is not None for h in om)
    shares = ", ".join(pm_text(share[h], share_err.get(h), ".2f")
                       if share.get(h) is not None else "-" for h in om)  # fmt: skip
    return ", ".join(one(h) for h in om), shares, bounded


class NotComputed(AttributeError):
    """A result of an analysis object was read before its ``compute``."""


class result:  # noqa: N801 (a descriptor, used like ``property``)
    """A result of an analysis object's ``compute`` (freud's manner): reading it before then
    raises :class:`NotComputed`; the docstring holds its unit."""

    def __init__(self, doc: str = "") -> None:
        self.__doc__ = doc

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, objtype: type | None = None) -> Any:
        if obj is None:
            return self
        try:
            return obj.__dict__["_results"][self.name]
        except KeyError:
            raise NotComputed(f"{type(obj).__name__}.{self.name}: call compute() first") from None

    def __set__(self, obj: Any, value: Any) -> None:
        obj.__dict__.setdefault("_results", {})[self.name] = value


@dataclass(frozen=True)
class Key:
    """A key of ``summary.json`` (a dotted path into its sections), its unit and meaning;
    ``table``: also a column of ``sweep.csv``."""

    name: str
    unit: str
    doc: str
    table: bool = False


def _fit(prefix: str, unit: dict[str, str], doc: str, table: tuple[str, ...] = ()) -> list[Key]:
    out = []
    for k, u in unit.items():
        out.append(Key(f"{prefix}.{k}", u, f"{doc}: {k}", k in table))
        if not k.startswith(("rms", "h", "I_", "tau_c", "contrast", "linear_layer")) or \
                k == "linear_layer":  # fmt: skip
            out.append(Key(f"{prefix}.{k}_err", u, f"{doc}: standard error of {k}",
                           f"{k}_err" in table))  # fmt: skip
    return out


KAPPA = "m/d (sigma = kappa gdot^2, m g/d^2 per 1/tau^2)"
BETA = "m/(d tau) (sigma per 1/tau)"
V = "sqrt(g d)"
_REGIME = "KE series over the regime's span"

#: The numbers whose errors the jackknife over the averaged windows checks, each with the key
#: of its error in the summary: that error becomes the larger of the fit's and the jackknife's.
JACKKNIFE_ERRORS = {
    "plug_thickness": "plug_thickness_err",
    "bagnold.kappa": "bagnold.kappa_err",
    "bagnold.v_slip": "bagnold.v_slip_err",
    "modified_bagnold.kappa": "modified_bagnold.kappa_err",
    "modified_bagnold.v_slip": "modified_bagnold.v_slip_err",
    "modified_bagnold.beta": "modified_bagnold.beta_err",
    "modified_bagnold.h": "modified_bagnold.h_err",
    **{f"{n}.{h}": f"{n}_err.{h}" for n in ("omega", "linear_share")
       for h in ("h/4", "h/2", "3h/4")},
    "stress_fit.kappa": "stress_fit.kappa_err",
    "stress_fit.beta": "stress_fit.beta_err",
    **{f"stress_fit.{n}.{h}": f"stress_fit.{n}_err.{h}" for n in ("omega", "linear_share")
       for h in ("h/4", "h/2", "3h/4")},
    "mu_I_fit.mu_0": "mu_I_fit.mu_0_err",
    "mu_I_fit.a": "mu_I_fit.a_err",
    "phi_I.phi_0": "phi_I.phi_0_err",
    "phi_I.b": "phi_I.b_err",
    **{f"contact_fabric.{k}": f"contact_fabric.{k}_err"
       for k in ("axis", "anisotropy", "misalignment", "share")},
}


SCHEMA: tuple[Key, ...] = (
    Key("regime", "", "steady, no_flow or unstable (analysis.Regime)", True),
    Key("regime_rule.relative_ke_change_over_window", "1", f"{_REGIME}: trend", True),
    Key("regime_rule.relative_ke_change_err", "1", f"{_REGIME}: its error"),
    Key("regime_rule.ke_per_grain", "m g d", f"{_REGIME}: mean KE per grain", True),
    Key("regime_rule.ke_per_grain_err", "m g d", f"{_REGIME}: its standard error, the "
        "largest of: from the window's 5 tau block means (AR(1)-scaled), the same with their "
        "correlation from the approach's longest span (approach.window_ke_err), and the "
        "scatter of window-length means about the approach (approach.wander x the mean): how "
        "well the flow's level is known from this run", True),
    Key("regime_rule.window", "tau", f"{_REGIME}: (t0, t1)"),
    Key("regime_rule.settled", "", f"{_REGIME}: |change| + 2 err within the tolerance"),
    Key("regime_rule.basis", "", f"{_REGIME}: what decided: trend (the window's line), arrest "
        "(KE below 1e-4) or approach (the approach fit over the flow: analysis.END_RULE)", True),
    Key("regime_rule.reason", "", f"{_REGIME}: the verdict in words, with the numbers that "
        "decided it"),
    Key("regime_rule.rule", "", "the regime rule in words, with its thresholds"),
    Key("theta", "deg", "inclination"),
    Key("A", "m g d", "cohesive well depth (eq. 6)"),
    Key("l", "d", "cohesive well width"),
    Key("surface_height", "d", "free surface above the base", True),
    Key("flowing_thickness", "d", "h of the modified Bagnold fit (surface - plug)", True),
    Key("plug_thickness", "d", "plug thickness w (analysis.PlugFinder)", True),
    Key("plug_thickness_err", "d", "the error of the interface's place", True),
    Key("plug_edge", "d", "how wide the interface is: the phi step's width, or half the "
        "velocity plug's range (not an error of w)", True),
    Key("plug_method", "", "volume_fraction_step or shear_rate", True),
    Key("plug_thickness_velocity", "d", "plug from the shear rate alone", True),
    Key("plug_thickness_velocity_range", "d", "it at half and twice the shear-rate criterion"),
    Key("plug_thickness_eq11", "d", "eq. 11's plug thickness", True),
    *[Key(f"plug_phi_step.{k}", u, f"phi step fit: {k}") for k, u in (
        ("phi_below", "1"), ("jump", "1"), ("jump_err", "1"), ("z_p", "d"), ("z_p_err", "d"),
        ("width", "d"), ("p_straight_line", "1"), ("shear_rate_at_step", "1 (of its maximum)"),
        ("resolved", "1 (0 or 1)"))],
    *[Key(f"plug_density.{k}", u, f"top layer against the layer below: {k}",
          k in ("jump", "jump_err", "significance")) for k, u in (
        ("phi_top", "1"), ("phi_below", "1"), ("jump", "1"), ("jump_err", "1"),
        ("significance", "1 (jump / jump_err)"), ("relative_jump", "1"), ("layers", "d"),
        ("error_from", ""))],
    *_fit("bagnold", {"kappa": KAPPA, "v_slip": V, "rms_residual": V, "h": "d"},
          "Bagnold fit, eq. 12", ("kappa", "kappa_err", "rms_residual")),
    *_fit("modified_bagnold", {"kappa": KAPPA, "beta": BETA, "v_slip": V, "rms_residual": V,
                               "h": "d", "h_err": "d", "h_from": "'fit', 'plug' or 'surface'",
                               "linear_layer": "d"},
          "modified Bagnold fit, eq. A5 corrected",
          ("kappa", "kappa_err", "beta", "beta_err", "rms_residual", "h", "h_err", "h_from")),
    *[Key(f"omega.{h}", "1", f"Omega = beta / (kappa gdot) at {h} (eq. 14); None where "
          "kappa is 0 within its error (omega_lower then bounds it)", True)
      for h in ("h/4", "h/2", "3h/4")],
    *[Key(f"omega_err.{h}", "1", f"error of Omega at {h}", True) for h in ("h/4", "h/2", "3h/4")],
    *[Key(f"omega_lower.{h}", "1", f"Omega > this at {h}, one-sided 95 % (kappa <= 0: inf; "
          "the larger of the fit's and the jackknife's errors)", True)
      for h in ("h/4", "h/2", "3h/4")],
    *[Key(f"linear_share.{h}", "1", f"Omega / (1 + Omega) at {h}: the linear term's share of "
          "the rate-dependent stress (1: Bingham, 0: Bagnold; defined where kappa is 0)",
          h == "h/2") for h in ("h/4", "h/2", "3h/4")],
    *[Key(f"linear_share_err.{h}", "1", f"error of the linear share at {h}", h == "h/2")
      for h in ("h/4", "h/2", "3h/4")],
    Key("bond_number", "1 (peak cohesive force / m g)", "cohesion against gravity", True),
    *_fit("stress_fit", {"kappa": KAPPA, "beta": BETA, "tau_c": "m g/d^2",
                         "rms_residual": "m g/d^2"},
          "tau - tau_c = kappa gdot^2 + beta gdot from the measured stress"),
    *[Key(f"stress_fit.omega.{h}", "1", f"Omega at {h} from the stress fit's kappa and beta "
          "and the measured gdot (independent of the velocity fit); None where its kappa "
          "is 0 within its error", h == "h/2")
      for h in ("h/4", "h/2", "3h/4")],
    *[Key(f"stress_fit.omega_err.{h}", "1", f"error of the stress fit's Omega at {h}",
          h == "h/2") for h in ("h/4", "h/2", "3h/4")],
    *[Key(f"stress_fit.linear_share.{h}", "1", f"beta / (beta + kappa gdot) at {h} from the "
          "stress fit (any sign of kappa: above 1 where it is negative)", h == "h/2")
      for h in ("h/4", "h/2", "3h/4")],
    *[Key(f"stress_fit.linear_share_err.{h}", "1", f"error of the stress fit's linear share "
          f"at {h}", h == "h/2") for h in ("h/4", "h/2", "3h/4")],
    *[Key(f"momentum_balance.{a}_{b}_rel_dev", "1", f"measured {a} against the balance: {b}")
      for a in ("tau", "tau_inertial", "szz", "szz_inertial") for b in ("max", "rms")],
    *[Key(f"mu_I.{k}", u, f"mu(I) per bin: {k}") for k, u in (
        ("z", "d"), ("I", "1"), ("mu", "1"), ("phi", "1"), ("coh", "1"))],
    *_fit("mu_I_fit", {"mu_0": "1", "a": "1", "I_min": "1", "I_max": "1", "rms_residual": "1"},
          "mu = mu_0 + a I", ("mu_0", "a")),
    *_fit("phi_I", {"phi_0": "1", "b": "1", "I_min": "1", "I_max": "1", "contrast_max": "1",
                    "rms_residual": "1"}, "phi = phi_0 - b I", ("phi_0", "b")),
    Key("cohesion_number_at_base", "1", "peak cohesive force / sigma_zz at the base"),
    *[Key(f"contact_lifetimes.{k}", u, f"contacts in the slab (Fig. 8): {k}{why}",
          k in ("n_closed", "fraction_longer_than_0.3tau", "survival_0.3tau",
                "survival_0.3tau_err")) for k, u, why in (
        ("n_closed", "1", ""), ("n_open", "1", " (still open at the end)"),
        ("mean", "tau", " (of the closed ones: short, as long ones outlast the window)"),
        ("n_longer_than_0.3tau", "1", " (closed)"),
        ("fraction_longer_than_0.3tau", "1", " (of the closed ones, as the histogram)"),
        ("survival_0.3tau", "1", " (Kaplan-Meier S(0.3 tau): the share of all that last "
         "longer, the open ones censored)"),
        ("survival_0.3tau_err", "1", ""), ("survival_0.3tau_err_greenwood", "1", ""),
        ("survival_0.3tau_err_jackknife", "1", " (over blocks of start time)"),
        ("survival_error_from", "", ""),
        ("median_lifetime", "tau", " (Kaplan-Meier: where S falls to 1/2)"),
        ("median_lifetime_err", "tau", " (jackknife over blocks of start time)"))],
    *[Key(f"contact_survival_by_height.{k}", u, "the bed's contacts (centres within 1.01 d) by "
          f"height (analysis.SurvivalByHeight): {k}{why}", k in (
              "plug.survival", "plug.survival_err", "flowing.survival", "flowing.survival_err",
              "strain_flowing", "strain_flowing_err")) for k, u, why in (
        ("probe", "tau", " (S at this duration)"), ("dz", "d", " (bin width)"),
        ("plug_edge", "d", " (h - w above the base)"),
        *[(f"{part}.{k}", u, f" ({where}){why}") for part, where in (
            ("plug", "contacts above the plug's edge"), ("flowing", "contacts below it"))
          for k, u, why in (("n", "1", ""), ("survival", "1", ": S(probe)"),
                            ("survival_err", "1", ""), ("median", "tau", ": median lifetime"),
                            ("median_err", "tau", ""))],
        ("strain_flowing", "1", " (median lifetime x |dv_x/dz|, mean over the flowing "
         "layer's bins)"), ("strain_flowing_err", "1", ""),
        ("strain_spread", "1", " (the bins' relative standard deviation)"))],
    *[Key(f"contact_orientation.{k}", u, "the flowing layer's contacts, their normals when "
          f"first and last seen (analysis.ContactOrientation): {k}{why}", k in (
              "births.axis", "deaths.axis", "turning_ratio", "turning_ratio_err"))
      for k, u, why in (
        ("layer", "d", " (its heights above the base)"), ("n_births", "1", ""),
        ("n_deaths", "1", " (closed contacts)"),
        ("median", "tau", " (the median lifetime that splits short from long)"),
        ("shear_rate", "1/tau", " (the layer's mean dv_x/dz)"),
        *[(f"{part}.{k}", u, f" ({what}){why}") for part, what in (
            ("births", "all, when first seen"), ("deaths", "the closed, when last seen"),
            ("short_births", "shorter than the median, first seen"),
            ("short_deaths", "shorter than the median, last seen"),
            ("long_births", "outlasting the median, first seen"),
            ("long_deaths", "outlasting the median, closed, last seen"))
          for k, u, why in (("axis", "deg", ": the fabric's major axis from the flow "
                             "direction towards +z"), ("axis_err", "deg", ""),
                            ("anisotropy", "1", ": (l+ - l-) / (l+ + l-) in the x-z plane"),
                            ("anisotropy_err", "1", ""), ("n", "1", ""))],
        ("turning", "deg", " (mean turn of the closed contacts' normals; negative: with the "
         "shear)"), ("turning_affine", "deg", " (the mean flow's turn over each one's strain)"),
        ("turning_ratio", "1", " (summed turning / summed affine turning)"),
        ("turning_ratio_err", "1", " (jackknife over blocks of start time)"),
        *[(f"{part}.{k}", "1", f" ({what}){why}") for part, what in (
            ("births", "all"), ("short_births", "shorter than the median"),
            ("long_births", "outlasting the median"))
          for k, why in (("recontact", ": the share whose pair's contact before ended "
                          "within 0.1 tau"), ("recontact_err", ""))])],
    *[Key(f"contact_fabric.{k}", u, "the touching contacts' fabric in the flowing layer "
          f"against the contact stress (analysis.FabricProfile): {k}{why}", k in (
              "anisotropy", "share", "share_err")) for k, u, why in (
        ("layer", "d", " (its heights above the base)"),
        ("axis", "deg", " (the fabric's major axis from the flow direction towards +z)"),
        ("axis_err", "deg", ""), ("anisotropy", "1", " ((l+ - l-) / (l+ + l-) in the x-z plane)"),
        ("anisotropy_err", "1", ""),
        ("stress_axis", "deg", " (the contact stress's most compressive axis)"),
        ("stress_ratio", "1", " ((s1 - s2) / (s1 + s2) in the x-z plane)"),
        ("misalignment", "deg", " (fabric axis - stress axis)"), ("misalignment_err", "deg", ""),
        ("share", "1", " (anisotropy / stress_ratio: 1 where every contact carried the same "
         "normal force)"),
        ("share_err", "1", ""),
        ("stress_touching_normal", "1", " (the touching pairs' normal forces' part of "
         "stress_ratio)"), ("stress_tangential", "1", " (the tangential forces' part)"),
        ("stress_gap", "1", " (the cohesive gap's pairs' part)"),
        ("normal_forces", "1", " (stress_touching_normal - anisotropy: the normal forces' own "
         "anisotropy's part)"),
        ("pressure_gap", "1", " (the gap's share of the contact pressure; negative: a pull)"))],
    *[Key(f"contact_clusters.{k}", u, f"clusters of long-lived contacts: {k}") for k, u in (
        ("snapshots", "1"), ("grains", "1"), ("n_clusters", "1"), ("min_age", "tau"),
        ("range", "d"), ("sizes", "grains"), ("per_snapshot", "1"),
        ("clusters_per_snapshot", "1"), ("mean_size", "grains"), ("largest", "grains"),
        ("fraction_of_grains", "1"), ("z_mid", "d"), ("fraction_by_z", "1"),
        ("mean_height", "d"))],
    *[Key(f"until.{k}", u, f"run.until = 'steady': {k}", k in ("t_reached", "reason"))
      for k, u in (
        ("until", ""), ("regime", ""), ("reason", ""), ("max_time_reached", ""),
        ("flow_time", "tau"), ("t_reached", "tau"), ("window", "tau"),
        ("relative_ke_change", "1"), ("relative_ke_change_err", "1"), ("settled", ""),
        ("basis", ""), ("lifetimes_from", "tau"))],
    Key("approach.state", "", "the KE's approach to steady flow (analysis.ApproachFit): "
        "levelled, approaching, no_approach, no_flow or too_short", True),
    *_fit("approach", {"gap": "1 (1 - window mean KE / extrapolated steady KE)",
                       "ke_inf": "m g d", "relaxation_time": "tau"},
          "the KE's approach to steady flow", ("gap", "gap_err", "relaxation_time")),
    *[Key(f"approach.{k}", u, f"the KE's approach to steady flow: {k}") for k, u in (
        ("gap_range", "1"), ("window", "tau"), ("spans", "1 (of the flow time)"),
        ("gap_by_span", "1"))],
    Key("approach.wander", "1", "the standard deviation of window-length means of the KE about "
        "its fitted approach, relative to the steady KE: its wander slower than the window", True),
    Key("approach.wander_stretches", "1", "the window-length stretches approach.wander is from"),
    Key("approach.window_ke_err", "m g d", "standard error of the window's mean KE with its "
        "blocks' correlation measured on the longest span (analysis.ApproachFit)"),
    Key("start_from.start_from", "", "the run this one continues"),
    Key("start_from.start_time", "tau", "its clock at the start"),
    Key("averaged_windows", "1", "profile windows averaged"),
    Key("steady_window", "tau", "(t0, t1) averaged"),
    *[Key(f"plug_history.{k}", u, f"velocity plug through time: {k}",
          k in ("growth_rate", "growth_rate_err")) for k, u in (
        ("block", "tau"), ("growth_rate", "d/tau"), ("growth_rate_err", "d/tau"),
        ("fit_window", "tau"), ("blocks", "1"))],
    Key("jackknife.blocks", "1", "blocks of the averaged windows left out in turn "
        "(analysis.JackknifeErrors)"),
    Key("jackknife.block_time", "tau", "the length of a block"),
    *[Key(f"jackknife.{part}.{e}", "that of the number", f"{what} of {k}")
      for k, e in JACKKNIFE_ERRORS.items()
      for part, what in (("err", "jackknife standard error"), ("fit_err", "the fit's error"))],
    *[Key(f"jackknife.{part}.{k}", "that of the number", f"{what} of {k} across the averaged "
          "span (a line through the blocks' pseudo-values)", k in ("omega.h/2",
                                                                   "modified_bagnold.beta"))
      for k in JACKKNIFE_ERRORS
      for part, what in (("drift", "change"), ("drift_err", "standard error of the change"))],
    Key("window_scatter.n", "1", "the averaging window and the earlier stretches of its length "
        "of the same levelled flow measured (analysis.WindowScatter)"),
    Key("window_scatter.stretches", "tau", "(t0, t1) of each, the window first"),
    *[Key(f"window_scatter.sd.{k}", "that of the number", f"standard deviation of {k} over the "
          "stretches: one window's error with the flow's slow wander", k == "omega.h/2")
      for k in JACKKNIFE_ERRORS],
    Key("units", "", "the unit of every key (this schema)"),
)  # fmt: skip
_NAMES = {k.name for k in SCHEMA}
#: The contact numbers with errors measured again on the lifetime probes (earlier stretches of
#: the flow, ``analyze.probe_scatter``), each with the key of its error.
PROBE_ERRORS = {n: n + "_err" for n in sorted(_NAMES) if n + "_err" in _NAMES and n.split(".")[0]
                in ("contact_lifetimes", "contact_survival_by_height", "contact_orientation")}
SCHEMA += (
    Key("lifetime_probes.n", "1", "the window's contacts and the probes of the same levelled "
        "flow measured (analyze.probe_scatter)"),
    Key("lifetime_probes.probes", "tau", "[k, first start, last start] of each probe measured"),
    *[Key(f"lifetime_probes.sd.{k}", "that of the number", f"standard deviation of {k} over "
          "the window's contacts and the probes': one span's error with the flow's wander",
          k == "contact_lifetimes.survival_0.3tau") for k in PROBE_ERRORS],
)  # fmt: skip
KEYS = {k.name: k for k in SCHEMA}
TABLE_KEYS = tuple(k.name for k in SCHEMA if k.table)


def judged_at_end(summary: dict[str, Any]) -> bool:
    """Whether a summary's regime is the end-of-run rule's (``analysis.Regime.at_end``): a run
    of fixed length, or one run until steady that reached max_time without a verdict (the
    analysis judges it afresh); otherwise the regime is the verdict its run stopped on."""
    until = summary.get("until") or {}
    return not until or bool(until.get("max_time_reached") and until.get("regime") != "steady")


def units() -> dict[str, str]:
    """The unit of every key that has one (written into ``summary.json``)."""
    return {k.name: k.unit for k in SCHEMA if k.unit}


def leaves(summary: dict[str, Any], prefix: str = "") -> list[str]:
    """The dotted keys of a summary's values (``units`` as one)."""
    out = []
    for k, v in summary.items():
        name = prefix + k
        if isinstance(v, dict) and name != "units":
            out += leaves(v, name + ".")
        else:
            out.append(name)
    return out


def _locate(summary: dict[str, Any], key: str) -> tuple[dict[str, Any], str] | None:
    # The section holding ``key`` and the key there (keys may hold dots: longest match).
    if key not in KEYS:
        raise KeyError(f"{key!r} is not a key of the results schema (chuteflow.results)")
    v: Any = summary
    rest = key
    while isinstance(v, dict):
        if rest in v:
            return v, rest
        for k in sorted(v, key=len, reverse=True):
            if rest.startswith(k + "."):
                v, rest = v[k], rest[len(k) + 1 :]
                break
        else:
            return None
    return None


def lookup(summary: dict[str, Any], key: str) -> Any:
    """``summary["omega"]["h/2"]`` for ``"omega.h/2"`` (keys may hold dots: longest match);
    None where the summary lacks it. A key outside :data:`SCHEMA` is refused."""
    found = _locate(summary, key)
    return None if found is None else found[0][found[1]]


def assign(summary: dict[str, Any], key: str, value: Any) -> None:
    """Set the number that :func:`lookup` reads at ``key`` (a leaf the summary has)."""
    found = _locate(summary, key)
    if found is None or isinstance(found[0][found[1]], dict):
        raise KeyError(f"{key!r} is not in this summary")
    found[0][found[1]] = value


def clean(x: Any) -> Any:
    """A value for JSON: numpy scalars as Python numbers, NaN and infinity as None."""
    if isinstance(x, Fitted):
        return clean([x.value, x.err])
    if isinstance(x, dict):
        return {k: clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x
