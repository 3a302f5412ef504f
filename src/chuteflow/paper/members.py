"""The members of a paper sweep as the claims and figures read them: configuration, summary,
files; and the small statistics they share (means over seeds, groups, Spearman's rho)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis import Profile, kappa_resolved
from ..files import read_csv
from ..results import lookup
from ..sweep import Member, Sweep, load_sweep, member_status
from .plans import Plan


@dataclass
class Result:
    """One member: its configuration values, summary and where its files are."""

    m: Member
    dir: Path
    status: str
    s: dict[str, Any]

    @property
    def steady(self) -> bool:
        """The regime rule called it steady: the claims (i)-(v) rest on such members only."""
        return self.s.get("regime") == "steady"

    @property
    def theta(self) -> float:
        return self.m.config.run.theta

    @property
    def A(self) -> float:
        return self.m.config.contact.A

    @property
    def kn(self) -> float:
        return self.m.config.contact.kn

    @property
    def size(self) -> float:
        g = self.m.config.geometry
        return float(g.H) if g.H is not None else float(g.N or 0)

    def get(self, *keys: str) -> float | None:
        """The summary's number at ``keys`` (a path of the results schema), else None."""
        v = lookup(self.s, ".".join(keys))
        return float(v) if isinstance(v, (int, float)) else None

    def omega(self, hk: str) -> float | None:
        """Omega at height ``hk`` if the modified-Bagnold fit determined it, else None: kappa
        known to better than 100 % and at least 5 % of the Bagnold fit's kappa (a fit that drops
        the Bagnold term bounds Omega from below only), Omega's error below max(|Omega|, 1)."""
        o, e = self.get("omega", hk), self.get("omega_err", hk)
        k, ke = self.get("modified_bagnold", "kappa"), self.get("modified_bagnold", "kappa_err")
        kb = self.get("bagnold", "kappa")
        if not finite(o, e, k, ke, kb) or not kappa_resolved(k, ke) or e >= max(abs(o), 1.0):
            return None
        return o if k >= 0.05 * kb else None

    def omega_err(self, hk: str) -> float | None:
        return self.get("omega_err", hk) if self.omega(hk) is not None else None

    def omega_lower(self, hk: str) -> float | None:
        """Omega's one-sided 95 % lower bound at ``hk`` where Omega itself is not determined
        (kappa zero within its errors), else None."""
        b = self.get("omega_lower", hk)
        return b if self.omega(hk) is None and finite(b) and b > 0 else None

    def law_drift(self, key: str = "omega.h/2") -> tuple[float, float] | None:
        """How much ``key`` changed across the averaging window (the jackknife blocks' line)
        and its error, where measured: a levelled KE does not make a steady law."""
        c, e = self.get("jackknife", "drift", key), self.get("jackknife", "drift_err", key)
        return (c, e) if finite(c, e) else None

    def yield_depth(self) -> float | None:
        """:func:`yield_depth` of this member's summary [d]."""
        return yield_depth(self.s)[0]

    def yield_depth_err(self) -> float | None:
        return yield_depth(self.s)[1]

    def profile(self) -> Profile | None:
        f = self.dir / "analysis" / "profile_mean.csv"
        if not f.exists():
            return None
        _, d = read_csv(f)
        return Profile(z=d["z"], phi=d["phi"], vx=d["vx"], vx_err=d.get("vx_err"),
                       tau=d.get("tau"), szz=d.get("szz"))


def collect(outdir: Path) -> tuple[Sweep, list[Result]]:
    sw = load_sweep(outdir / "sweep.toml")
    res = []
    for m in sw.members:
        d = outdir / "members" / m.name
        st = member_status(d).get("status", "pending")
        f = d / "analysis" / "summary.json"
        s = json.loads(f.read_text()) if st == "done" and f.exists() else {}
        res.append(Result(m, d, st, s))
    return sw, res


def lasting_share(r: Result) -> tuple[float | None, float | None]:
    """The share of contacts lasting over 0.3 tau and its error: the survival (open contacts
    censored) where the summary has it, else the closed contacts' fraction, without error."""
    s = r.get("contact_lifetimes", "survival_0.3tau")
    if s is not None:
        return s, r.get("contact_lifetimes", "survival_0.3tau_err")
    return r.get("contact_lifetimes", "fraction_longer_than_0.3tau"), None


def yield_depth(s: dict[str, Any]) -> tuple[float | None, float | None]:
    """How far below the surface the modified Bagnold law's yield point lies [d], and its
    error, from a run's summary: a second plug thickness, from the whole profile's fit rather
    than a shear-rate threshold (0.5 d, the top half bin, where the fit found none; its error
    then at least that). None where the summary has none."""
    top, h = lookup(s, "surface_height"), lookup(s, "modified_bagnold.h")
    if not (isinstance(top, (int, float)) and isinstance(h, (int, float)) and finite(top, h)):
        return None, None
    e = lookup(s, "modified_bagnold.h_err")
    e = float(e) if isinstance(e, (int, float)) else None
    if s.get("modified_bagnold", {}).get("h_from") == "surface":
        e = max(e or 0.0, 0.5)
    return float(top - h), (e if finite(e) and e > 0 else None)


def study(res: list[Result], name: str) -> list[Result]:
    return [r for r in res if name in r.m.studies and r.s]


def mean_over_seeds(vals: list[float | None], errs: list[float | None]) -> tuple[float, float, int]:
    """Mean over seeds and its error: with several seeds the standard error between them, but
    no less than the members' mean own uncertainty over sqrt(n) (two seeds that agree by
    chance say little about the scatter); with one, its own uncertainty (nan when none)."""
    v = [(x, e) for x, e in zip(vals, errs, strict=True) if x is not None and math.isfinite(x)]
    if not v:
        return math.nan, math.nan, 0
    x = np.array([a for a, _ in v])
    if len(x) > 1:
        own = [e for _, e in v if e is not None and math.isfinite(e)]
        se = float(x.std(ddof=1) / math.sqrt(len(x)))
        if own:
            se = max(se, float(np.mean(own)) / math.sqrt(len(x)))
        return float(x.mean()), se, len(x)
    e = v[0][1]
    return float(x[0]), float(e) if e is not None else math.nan, 1


def group(rs: list[Result], key, value, err=None) -> list[tuple[float, float, float, int]]:
    """[(x, mean, err, n)] over the distinct values of key(r), averaging seeds."""
    xs = sorted({key(r) for r in rs})
    out = []
    for x in xs:
        sel = [r for r in rs if key(r) == x]
        m, e, n = mean_over_seeds([value(r) for r in sel], [err(r) if err else None for r in sel])
        out.append((x, m, e, n))
    return out


HEIGHTS = ("h/4", "h/2", "3h/4")


def omega_bounds(rs: list[Result], key, hk: str) -> list[tuple[float, float, float, int]]:
    """[(x, bound, nan, n)]: per distinct key(r), the least of its members' lower bounds of
    Omega at ``hk`` (a mean of bounds bounds nothing), where any member has one."""
    out = []
    for x in sorted({key(r) for r in rs}):
        b = [v for r in rs if key(r) == x and (v := r.omega_lower(hk)) is not None]
        if b:
            out.append((x, min(b), math.nan, len(b)))
    return out


def omega_members(res: list[Result]) -> list[Result]:
    """The members Fig. 6 and claim (iii) read: the theta study and the A study, each once."""
    theta = study(res, "theta")
    return theta + [r for r in study(res, "A") if r not in theta]


def w_points(res: list[Result], pl: Plan) -> list[tuple[float, float, float, int]]:
    rs = [r for r in study(res, "A") if r.theta == pl.ref_theta]
    return group(rs, lambda r: r.A, lambda r: r.get("plug_thickness"),
                  lambda r: r.get("plug_thickness_err"))  # fmt: skip


def spearman(x: list[float], y: list[float]) -> float:
    if len(x) < 2:
        return math.nan
    from scipy.stats import spearmanr

    r = spearmanr(x, y).statistic
    return float(r) if r is not None and math.isfinite(r) else math.nan


def finite(*v: float | None) -> bool:
    return all(x is not None and math.isfinite(x) for x in v)


def pm(value: float, err: float) -> str:
    return f"{value:.4g} +- {err:.2g}" if finite(err) else f"{value:.4g} (one member)"


def flow_time(r: Result) -> float:
    """Tau of flow the member ran: to its verdict with run.until = 'steady', else run.steps."""
    t = r.get("until", "flow_time")
    return float(t) if t is not None else r.m.config.run.steps * r.m.config.run.dt


def verdict_change(r: Result) -> tuple[float | None, float | None, bool]:
    """(relative KE change over the averaging window, its error, settled): with run.until =
    'steady' from halt.json (the window is the span judged and the lifetimes' span after it;
    settled is the verdict's), else from the analysis window."""
    if r.get("until", "relative_ke_change") is not None:
        return (r.get("until", "relative_ke_change"), r.get("until", "relative_ke_change_err"),
                bool(r.get("until", "settled")))  # fmt: skip
    return (r.get("regime_rule", "relative_ke_change_over_window"),
            r.get("regime_rule", "relative_ke_change_err"),
            bool(r.get("regime_rule", "settled")))  # fmt: skip


def _approach_values(flowing: list[Result], key: str) -> list[float]:
    """The approach fit's finite ``key`` (gap, wander) of each flowing member that has one."""
    vals = [(r.s.get("approach") or {}).get(key) for r in flowing]
    return [float(v) for v in vals if v is not None and math.isfinite(v)]


def steadiness(rs: list[Result]) -> str:
    if not rs:
        return "no finished members"
    regs: dict[str, int] = {}
    for r in rs:
        regs[r.s.get("regime") or "?"] = regs.get(r.s.get("regime") or "?", 0) + 1
    flowing = [r for r in rs if r.s.get("regime") != "no_flow"]
    ch = [verdict_change(r)[0] for r in flowing]
    ch = [c for c in ch if c is not None]
    t = [flow_time(r) for r in rs]
    until = [r for r in flowing if r.m.config.run.until == "steady"]
    span = (f"; the KE of the flowing ones changed by {100 * min(ch):+.1f} to "
            f"{100 * max(ch):+.1f} % over their averaging windows") if ch else ""  # fmt: skip
    gaps = [r.s["approach"] for r in flowing if (r.s.get("approach") or {}).get("gap")
            is not None]  # fmt: skip
    if gaps:
        lv = sum(a["state"] == "levelled" for a in gaps)
        span += (f"; the window's KE lay {100 * min(a['gap'] for a in gaps):+.1f} to "
                 f"{100 * max(a['gap'] for a in gaps):+.1f} % below the extrapolated steady KE "
                 f"(approach fit), levelled to within tol in {lv} of {len(gaps)}")
        wa = _approach_values(flowing, "wander")
        if wa:
            span += (f"; window-length means of the KE wandered by {100 * min(wa):.1f} to "
                     f"{100 * max(wa):.1f} % about that fit ({len(wa)} measured)")
    if until:
        settled = sum(verdict_change(r)[2] for r in until)
        capped = sum(bool(r.get("until", "max_time_reached")) for r in until)
        span += (f"; run until steady: {settled} of {len(until)} settled (|change| + 2 err <= "
                 f"tol), {capped} stopped at max_time and judged by the end-of-run rule")
    return (f"{len(rs)} members, {min(t):.0f}-{max(t):.0f} tau of flow, regimes "
            + ", ".join(f"{k} {v}" for k, v in sorted(regs.items())) + span)


def approach_gap(r: Result) -> str:
    """The approach fit's gap to the extrapolated steady KE, in %, with its error and state."""
    a = r.s.get("approach") if r.s else None
    if not a:
        return ""
    if a.get("gap") is None:
        return a["state"]
    mark = "" if a["state"] == "approaching" else f" ({a['state']})"
    return f"{100 * a['gap']:+.1f} +- {100 * a['gap_err']:.1f}{mark}"


def steadiness_note(rs: list[Result]) -> str:
    """How steady the flows a figure draws were, in one line: the approach fit's states, the
    windows' gaps to the extrapolated steady KE and how far window means wander."""
    flowing = [r for r in rs if r.s and r.s.get("regime") != "no_flow"]
    if not flowing:
        return "no flowing members"
    appr = [r.s.get("approach") or {} for r in flowing]
    states: dict[str, int] = {}
    for a, r in zip(appr, flowing, strict=True):
        k = a.get("state") or r.s.get("regime") or "?"
        states[k] = states.get(k, 0) + 1
    out = (f"how steady ({len(flowing)} flowing): "
           + ", ".join(f"{n} {k}" for k, n in sorted(states.items())))
    gaps = _approach_values(flowing, "gap")
    if gaps:
        out += (f"; window KE {100 * min(gaps):+.1f} to {100 * max(gaps):+.1f} % below the "
                "extrapolated steady KE")
    wa = _approach_values(flowing, "wander")
    if wa:
        out += f"; window means wander {100 * min(wa):.1f}-{100 * max(wa):.1f} %"
    return out


def approach_wander(r: Result) -> str:
    """How far window-length means of the KE scatter about the approach fit, in %, and over
    how many stretches ("" where not measured)."""
    a = r.s.get("approach") if r.s else None
    if not a or a.get("wander") is None or not math.isfinite(a["wander"]):
        return ""
    return f"{100 * a['wander']:.1f} ({a['wander_stretches']})"


def ke_change(r: Result) -> str:
    """The KE change over the averaging window, with its error; * where the run was judged
    settled (2 sigma)."""
    c, e, settled = verdict_change(r)
    if c is None:
        return ""
    return f"{c:+.3f}" + (f" +- {e:.3f}" if e is not None else "") + ("*" if settled else "")
