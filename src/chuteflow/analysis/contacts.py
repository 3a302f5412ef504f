"""Contact lifetimes (Fig. 8): Kaplan-Meier survival, by height, the orientation of
contacts as they form and break, and the fabric's profile."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..results import NAN, Fitted, result
from .base import Analysis, jackknife_se
from .profiles import CONTACT_STRESS, STRESS_PARTS, Profile, free_surface


def time_blocks(t: np.ndarray, blocks: int) -> np.ndarray:
    """Which of ``blocks`` equal spans of [min t, max t] each time falls in (0 .. blocks - 1),
    for jackknives over blocks of start time."""
    edges = np.linspace(t.min(), t.max(), blocks + 1)
    return np.clip(np.searchsorted(edges, t, side="right") - 1, 0, blocks - 1)


def _kaplan_meier(d: np.ndarray, ended: np.ndarray) -> tuple[np.ndarray, ...]:
    # The product-limit estimate over the distinct durations: (times, at risk, ended there,
    # S just after each time). A contact censored at t was still at risk at t.
    t, inv = np.unique(d, return_inverse=True)
    deaths = np.bincount(inv, weights=ended.astype(float), minlength=t.size)
    leaving = np.bincount(inv, minlength=t.size).astype(float)
    at_risk = d.size - np.concatenate([[0.0], np.cumsum(leaving)[:-1]])
    s = np.cumprod(1.0 - deaths / at_risk)
    return t, at_risk, deaths, s


def _median_of(t: np.ndarray, s: np.ndarray) -> float:
    below = np.flatnonzero(s <= 0.5)  # the shortest time with S <= 1/2 (NaN if S stays above)
    return float(t[below[0]]) if below.size else math.nan


def _survival_at(t: np.ndarray, s: np.ndarray, when: float) -> float:
    k = np.searchsorted(t, when, side="right")  # S at the last time <= when
    return 1.0 if k == 0 else float(s[k - 1])


@dataclass
class ContactSurvival(Analysis):
    """How long contacts last: the Kaplan-Meier survival S(t) = P(lifetime > t) of the contacts
    that began while the slab was sampled (SPEC §6, beyond the paper's Fig. 8).

    The paper's histogram counts the contacts that both began and ended in its 10 tau window;
    a long contact is less likely to end in it, and one still open at the end is not counted,
    so the closed contacts' fraction above ``probe`` is biased low (on the quick job's bed
    0.75 of closed contacts outlast 0.3 tau where 17 % of all were still open at the end). Here
    the open ones count as censored at their observed duration (the product-limit estimator).

    Errors: Greenwood's formula takes contacts as independent, which they are not (grains
    share contacts, a plug moves as one); where the contacts' start times are known, a
    delete-one-block jackknife over ``blocks`` equal spans of start time, which sees that
    correlation. ``probe_err`` is the larger of the two.

    ``compute(durations, still_open, starts=None)``: durations [tau] (a contact seen at t1 to
    t2 every dt lasted t2 - t1 + dt; an open one at least that), booleans, first-seen times
    [tau]. Durations are rounded to 1e-9 tau so that the sampling grid's round-off does not
    split a time."""

    probe: float = 0.3
    blocks: int = 6
    times = result("the distinct durations [tau]")
    survival = result("S just after each of ``times`` (1)")
    survival_err = result("Greenwood's standard error of ``survival`` (1)")
    probe_value = result("S(probe): the share of contacts that last longer than probe (1)")
    probe_err = result("its standard error: the larger of Greenwood's and the jackknife's")
    probe_err_greenwood = result("Greenwood's (contacts taken as independent)")
    probe_err_jackknife = result("the jackknife's over blocks of start time (NaN: no starts)")
    median = result("the shortest time with S <= 1/2 [tau] (NaN if S stays above)")
    median_err = result("its jackknife standard error over blocks of start time, at least half "
                        "the durations' grid (the sampling interval) [tau] (NaN: no starts, or "
                        "S stays above 1/2 without a block)")
    closed_longer = result("how many closed contacts lasted longer than probe")
    closed_fraction = result("the closed contacts' fraction longer than probe, as a histogram "
                             "of the closed ones gives it (1)")
    n_closed = result("contacts that ended while sampled")
    n_open = result("contacts still open at the last sample (censored)")
    closed = result("the closed contacts' durations, sorted [tau]")

    def compute(self, durations: np.ndarray, still_open: np.ndarray,
                starts: np.ndarray | None = None) -> ContactSurvival:  # fmt: skip
        if not self.probe > 0:
            raise ValueError(f"ContactSurvival: probe = {self.probe} tau; it must be > 0")
        if self.blocks < 2:
            raise ValueError(f"ContactSurvival: blocks = {self.blocks}; it must be >= 2")
        d = np.round(np.asarray(durations, float), 9)
        ended = ~np.asarray(still_open, bool)
        if d.shape != ended.shape:
            raise ValueError("ContactSurvival: durations and still_open differ in length")
        self.n_closed, self.n_open = int(ended.sum()), int((~ended).sum())
        self.closed = np.sort(d[ended])
        self.closed_longer = int((self.closed > self.probe).sum())
        self.closed_fraction = self.closed_longer / self.n_closed if ended.any() else NAN.value
        if d.size == 0:
            self.times = self.survival = self.survival_err = np.zeros(0)
            self.probe_value = self.probe_err = self.probe_err_greenwood = math.nan
            self.probe_err_jackknife = self.median = self.median_err = math.nan
            return self
        t, at_risk, deaths, s = _kaplan_meier(d, ended)
        # Greenwood; where every contact at risk ended, S is 0 from there and so is its error.
        live = at_risk > deaths
        terms = np.divide(deaths, at_risk * (at_risk - deaths), out=np.zeros_like(deaths),
                          where=live)
        var = np.where(np.cumsum(~live) == 0, s**2 * np.cumsum(terms), 0.0)
        self.times, self.survival, self.survival_err = t, s, np.sqrt(var)
        k = np.searchsorted(t, self.probe, side="right")
        self.probe_value = _survival_at(t, s, self.probe)
        self.probe_err_greenwood = 0.0 if k == 0 else float(self.survival_err[k - 1])
        self.median = _median_of(t, s)
        self.probe_err_jackknife = self.median_err = math.nan
        if starts is not None:
            st = np.asarray(starts, float)
            if st.shape == d.shape and st.size and np.all(np.isfinite(st)):
                block = time_blocks(st, self.blocks)
                x, med = [], []
                for b in range(self.blocks):
                    keep = block != b
                    if keep.any():
                        tb, _, _, sb = _kaplan_meier(d[keep], ended[keep])
                        x.append(_survival_at(tb, sb, self.probe))
                        med.append(_median_of(tb, sb))
                if len(x) == self.blocks:
                    self.probe_err_jackknife = jackknife_se(np.array(x))
                    if np.all(np.isfinite(med)):
                        # The durations are multiples of the sampling interval: a median
                        # the blocks all agree on is still known only to that grid.
                        step = np.diff(t)
                        grid = float(step.min()) if step.size else 0.0
                        self.median_err = max(jackknife_se(np.array(med)), 0.5 * grid)
        self.probe_err = float(np.nanmax([self.probe_err_greenwood, self.probe_err_jackknife]))
        return self

    @property
    def error_from(self) -> str:
        return ("the larger of Greenwood's formula and a jackknife over "
                f"{self.blocks} blocks of start time"
                if math.isfinite(self.probe_err_jackknife)
                else "Greenwood's formula (no start times: contacts taken as independent)")

    def to_dict(self) -> dict[str, Any]:
        p = f"{self.probe:g}tau"
        return {f"survival_{p}": self.probe_value, f"survival_{p}_err": self.probe_err,
                f"survival_{p}_err_greenwood": self.probe_err_greenwood,
                f"survival_{p}_err_jackknife": self.probe_err_jackknife,
                "survival_error_from": self.error_from, "median_lifetime": self.median,
                "median_lifetime_err": self.median_err}

    def plot(self, ax: Any = None) -> Any:
        """S(t) with its Greenwood band, beside the closed contacts' own (the histogram's)."""
        ax = self._axis(ax)
        ax.step(self.times, self.survival, where="post", color="C0",
                label="Kaplan-Meier (open contacts censored)")
        lo, hi = self.survival - self.survival_err, self.survival + self.survival_err
        ax.fill_between(self.times, lo, hi, step="post", color="C0", alpha=0.25, lw=0)
        c = self.closed
        if c.size:
            ax.step(c, 1.0 - np.arange(1, c.size + 1) / c.size, where="post", color="C1",
                    ls="--", label="closed contacts only (the histogram's)")
        ax.axvline(self.probe, color="r", ls="--", lw=1)
        ax.set_xscale("log")
        ax.set_xlabel(r"contact duration $t$ [$\tau$]")
        ax.set_ylabel(r"$S(t)$ = share lasting longer")
        ax.legend(fontsize=8)
        return ax


@dataclass
class SurvivalByHeight(Analysis):
    """How long contacts last at each height of the bed, and the strain a contact lasts (beyond
    the paper, whose Fig. 8 is one slab): in a sheared layer a contact is carried apart by the
    shear, so its lifetime should scale as 1/|dv_x/dz|; in the plug it outlasts the sampling.

    Contacts are binned by their midpoint's height when first seen, in bins of ``dz`` [d] from
    the top of the base; per bin the Kaplan-Meier survival (:class:`ContactSurvival`, the
    contacts still open at the end censored) gives S(``probe``) and the median lifetime with
    their errors. With a profile, each bin's mean |dv_x/dz| over the profile's bins inside it,
    and ``strain`` = median x |dv_x/dz|: the shear strain over which half the contacts broke.
    ``plug`` and ``flowing`` are the survival of all contacts above and below the plug's edge
    (h - w), ``strain_flowing`` the mean strain over the flowing layer's bins (at least
    ``min_contacts`` contacts each) with its standard error, and ``strain_spread`` their
    relative standard deviation: a lifetime set by the shear alone gives a spread as small as
    the bins' errors allow.

    ``compute(durations, still_open, z, starts=None, profile=None, plug_thickness=0)``:
    durations [tau], booleans, heights [d from the top of the base], first-seen times [tau],
    a :class:`Profile` (z from the top of the base) and w [d]."""

    probe: float = 0.3
    dz: float = 2.0
    min_contacts: int = 100
    z = result("the bins' centres [d from the top of the base]")
    n = result("contacts per bin (closed and still open)")
    survival = result("S(probe) per bin (1)")
    survival_err = result("its standard error per bin (ContactSurvival.probe_err)")
    median = result("median lifetime per bin [tau] (NaN where S stays above 1/2)")
    median_err = result("its jackknife standard error per bin [tau]")
    shear_rate = result("mean |dv_x/dz| per bin [1/tau] (NaN without a profile)")
    strain = result("median x |dv_x/dz| per bin (1)")
    plug_edge = result("h - w [d from the top of the base] (NaN without a profile)")
    surface_height = result("h [d from the top of the base] (NaN without a profile)")
    flowing_bins = result("which bins ``strain_flowing`` is the mean of (booleans)")
    plug = result("ContactSurvival of the contacts above the plug's edge (None: no plug)")
    flowing = result("ContactSurvival of those below it (all of them without a profile)")
    strain_flowing = result("mean of ``strain`` over the flowing layer's bins (Fitted)")
    strain_spread = result("their standard deviation relative to the mean (1)")

    def compute(self, durations: np.ndarray, still_open: np.ndarray, z: np.ndarray,
                starts: np.ndarray | None = None, profile: Profile | None = None,
                plug_thickness: float = 0.0) -> SurvivalByHeight:  # fmt: skip
        if not (self.dz > 0 and self.min_contacts >= 1):
            raise ValueError(f"SurvivalByHeight: dz = {self.dz} d (> 0), min_contacts = "
                             f"{self.min_contacts} (>= 1)")
        d, opened, z = (np.asarray(a) for a in (durations, still_open, z))
        st = None if starts is None else np.asarray(starts, float)
        if not d.shape == opened.shape == z.shape:
            raise ValueError("SurvivalByHeight: durations, still_open and z differ in length")
        ok = np.isfinite(z)
        d, opened, z, st = d[ok], opened[ok], z[ok], None if st is None else st[ok]

        def survival(sel: np.ndarray) -> ContactSurvival:
            return ContactSurvival(self.probe).compute(
                d[sel], opened[sel], None if st is None else st[sel])

        # From the base's top up; the contacts with base grains, whose midpoints can lie a
        # little below it, count in the first bin.
        edges = np.arange(0.0, max(float(z.max()) if z.size else 0.0, 0.0) + self.dz, self.dz)
        if edges.size < 2:
            edges = np.array([0.0, self.dz])
        k = np.clip(np.searchsorted(edges, z, side="right") - 1, 0, edges.size - 2)
        self.z = 0.5 * (edges[:-1] + edges[1:])
        self.n = np.bincount(k, minlength=self.z.size)
        fits = [survival(k == b) for b in range(self.z.size)]
        self.survival = np.array([f.probe_value for f in fits])
        self.survival_err = np.array([f.probe_err for f in fits])
        self.median = np.array([f.median for f in fits])
        self.median_err = np.array([f.median_err for f in fits])
        self.shear_rate = np.full(self.z.size, math.nan)
        self.plug_edge = self.surface_height = math.nan
        if profile is not None:
            g = np.abs(profile.shear_rate())
            for b in range(self.z.size):
                inside = (profile.z >= edges[b]) & (profile.z < edges[b + 1])
                if inside.any():
                    self.shear_rate[b] = float(g[inside].mean())
            self.surface_height = free_surface(profile)[0]
            self.plug_edge = self.surface_height - plug_thickness
        self.strain = self.median * self.shear_rate
        if math.isfinite(self.plug_edge) and plug_thickness > 0:
            self.plug, self.flowing = survival(z > self.plug_edge), survival(z <= self.plug_edge)
        else:
            self.plug, self.flowing = None, survival(np.ones(z.size, bool))
        flow = ((edges[1:] <= self.plug_edge if math.isfinite(self.plug_edge)
                 else np.ones(self.z.size, bool))
                & (self.n >= self.min_contacts) & np.isfinite(self.strain))  # fmt: skip
        self.flowing_bins = flow
        x = self.strain[flow]
        if x.size >= 2:
            mean = float(x.mean())
            self.strain_flowing = Fitted(mean, float(x.std(ddof=1)) / math.sqrt(x.size))
            self.strain_spread = float(x.std(ddof=1)) / mean if mean > 0 else math.nan
        else:
            self.strain_flowing, self.strain_spread = NAN, math.nan
        return self

    def rows(self) -> list[dict[str, Any]]:
        """One row per bin, for ``contact_survival_by_height.csv``."""
        keys = ("z", "n", "survival", "survival_err", "median", "median_err", "shear_rate",
                "strain")
        return [{k: getattr(self, k)[b] for k in keys} for b in range(self.z.size)]

    def to_dict(self) -> dict[str, Any]:
        def part(s: ContactSurvival) -> dict[str, Any]:
            return {"n": s.n_closed + s.n_open, "survival": s.probe_value,
                    "survival_err": s.probe_err, "median": s.median, "median_err": s.median_err}

        parts = {k: part(s) for k, s in (("plug", self.plug), ("flowing", self.flowing))
                 if s is not None}  # fmt: skip
        return {"probe": self.probe, "dz": self.dz, "plug_edge": self.plug_edge, **parts,
                **self.strain_flowing.items("strain_flowing"),
                "strain_spread": self.strain_spread}  # fmt: skip

    def plot(self, ax: Any = None) -> Any:
        """S(probe) against height (bins of at least ``min_contacts``), with the plug's edge
        and the free surface."""
        ax = self._axis(ax)
        k = self.n >= self.min_contacts
        ax.errorbar(self.survival[k], self.z[k], xerr=self.survival_err[k], fmt="o-", ms=3,
                    capsize=2)  # fmt: skip
        if math.isfinite(self.plug_edge):
            ax.axhline(self.plug_edge, color="r", ls="--", lw=1, label="plug edge h - w")
            ax.axhline(self.surface_height, color="k", ls=":", lw=0.8, label="free surface")
            ax.legend(fontsize=8)
        ax.set_xlabel(rf"$S({self.probe:g}\tau)$ = share lasting longer")
        ax.set_ylabel("z above the base [d]")
        return ax


def _fabric_axis(n: np.ndarray) -> tuple[float, float]:
    """The major axis [deg from +x towards +z, in [0, 180)] and the anisotropy (1) of the
    fabric <n n> of unit normals (M, 3) in the x-z plane: (l+ - l-) / (l+ + l-) of its 2 x 2
    block's eigenvalues."""
    if n.shape[0] == 0:
        return math.nan, math.nan
    return _tensor_axis(*(float(np.mean(a)) for a in (n[:, 0] ** 2, n[:, 2] ** 2,
                                                      n[:, 0] * n[:, 2])))  # fmt: skip


def _tensor_axis(fxx: float, fzz: float, fxz: float) -> tuple[float, float]:
    """A symmetric tensor's major axis in the x-z plane [deg from +x towards +z, in [0, 180)]
    and its anisotropy (l+ - l-) / (l+ + l-)."""
    angle = math.degrees(0.5 * math.atan2(2.0 * fxz, fxx - fzz)) % 180.0
    trace = fxx + fzz
    return angle, math.hypot(fxx - fzz, 2.0 * fxz) / trace if trace > 0 else math.nan


def _wrapped(a: np.ndarray, about: float, period: float = 180.0) -> np.ndarray:
    """Angles [deg] as differences from ``about`` within +-period / 2."""
    return (a - about + 0.5 * period) % period - 0.5 * period


@dataclass
class ContactOrientation(Analysis):
    """How contacts form and break in the shear (beyond the paper): the fabric of the contacts'
    normals when first seen (births) and when last seen (deaths) in the flowing layer, and how
    far a contact turns while it lasts against the mean flow's turning.

    In a layer sheared with v_x rising with height, grains close along the compressive axis
    (135 deg from the flow direction, the upper grain upstream) and part along the extensional
    one (45 deg). The normal n points from the lower grain's centre to the upper's; angles are
    in the x-z plane from +x towards +z. Per set of normals: the fabric <n n>'s major axis and
    its anisotropy (:func:`_fabric_axis`), with jackknife errors over ``blocks`` spans of start
    time. ``short`` and ``long`` split the closed contacts at the layer's median lifetime
    (Kaplan-Meier, the open ones censored; the open ones count as long for births).

    Turning: a pair carried by the mean flow, its branch (b_x, b_z) sheared to
    (b_x + gamma b_z, b_z) over the strain gamma = dv_x/dz x duration, turns by the affine
    angle; ``turning_ratio`` is the contacts' summed turning (in the x-z plane, weighted by
    n_x^2 + n_z^2 at birth) over their summed affine turning: 1 when contacts turn with the
    mean flow, below 1 when they are held against it. Needs a profile.

    Re-contacts: with the pairs known, a birth is a re-contact when the same pair's contact
    before it ended at most ``recontact_gap`` [tau] earlier (births in the first
    ``recontact_gap`` of the sampling, whose past is unseen, left out); ``recontact`` gives
    the share for all births and for the short and long ones, with binomial errors.

    ``compute(durations, still_open, z, births, deaths, starts=None, profile=None,
    plug_thickness=0, pairs=None)``: durations [tau], booleans, heights [d from the top of the
    base], unit normals (M, 3) when first and last seen, first-seen times [tau], a
    :class:`Profile`, w [d] and each contact's pair (-1: unknown)."""

    blocks: int = 6
    bins: int = 18
    recontact_gap: float = 0.1
    recontact = result("dict: births, short_births, long_births -> the share of re-contacts "
                       "(Fitted; NaN without pairs)")
    layer = result("the flowing layer's heights (lo, hi) [d from the top of the base]")
    n_births = result("contacts whose births count (closed and open, in the layer)")
    n_deaths = result("closed contacts whose deaths count")
    median = result("the layer's median lifetime that splits short from long [tau]")
    axes = result("dict: births, deaths, short_births, short_deaths, long_births, long_deaths "
                  "-> (axis [deg] Fitted, anisotropy Fitted, count)")
    shear_rate = result("the layer's mean dv_x/dz [1/tau] (NaN without a profile)")
    turning = result("mean turning of the closed contacts [deg] (negative: with the shear)")
    turning_affine = result("their mean affine turning [deg]")
    turning_ratio = result("summed turning / summed affine turning (Fitted)")
    edges = result("angle bin edges [deg]")
    density = result("dict: births, deaths, long_births, long_deaths -> probability density "
                     "of the in-plane angle per bin [1/deg]")

    def compute(self, durations: np.ndarray, still_open: np.ndarray, z: np.ndarray,
                births: np.ndarray, deaths: np.ndarray, starts: np.ndarray | None = None,
                profile: Profile | None = None, plug_thickness: float = 0.0,
                pairs: np.ndarray | None = None) -> ContactOrientation:  # fmt: skip
        if not (self.blocks >= 2 and self.bins >= 2 and self.recontact_gap > 0):
            raise ValueError(f"ContactOrientation: blocks = {self.blocks} (>= 2), bins = "
                             f"{self.bins} (>= 2), recontact_gap = {self.recontact_gap} tau "
                             "(> 0)")
        d, opened, z = (np.asarray(a) for a in (durations, still_open, z))
        n0, n1 = np.asarray(births, float), np.asarray(deaths, float)
        if not (d.shape == opened.shape == z.shape and n0.shape == n1.shape == (d.size, 3)):
            raise ValueError("ContactOrientation: durations, still_open, z and the normals "
                             "(M, 3) differ in length")
        st = np.full(d.size, math.nan) if starts is None else np.asarray(starts, float)
        hi = math.inf
        rate = None
        if profile is not None:
            hi = free_surface(profile)[0] - plug_thickness
            g = profile.shear_rate()
            inside = profile.z <= hi
            self.shear_rate = float(np.mean(g[inside])) if inside.any() else math.nan
            rate = np.interp(z, profile.z, g)
        else:
            self.shear_rate = math.nan
        self.layer = (0.0 if profile is not None else -math.inf, hi)
        ok = np.isfinite(z) & np.isfinite(n0).all(axis=1) & (z <= hi)
        if profile is not None:
            ok &= z >= 0.0
        closed = ok & ~opened
        self.median = ContactSurvival().compute(d[ok], opened[ok]).median if ok.any() \
            else math.nan  # fmt: skip
        long = ok & (d >= self.median) if math.isfinite(self.median) else np.zeros(d.size, bool)
        short = closed & ~long
        dead = closed & np.isfinite(n1).all(axis=1)
        block = self._blocks(st)
        sets = {"births": (n0, ok), "deaths": (n1, dead), "short_births": (n0, short),
                "short_deaths": (n1, short & dead), "long_births": (n0, long),
                "long_deaths": (n1, long & dead)}  # fmt: skip
        self.axes = {k: self._fabric(n, sel, block) for k, (n, sel) in sets.items()}
        self.n_births, self.n_deaths = int(ok.sum()), int(dead.sum())
        self.edges = np.linspace(0.0, 180.0, self.bins + 1)
        self.density = {}
        for k in ("births", "deaths", "long_births", "long_deaths"):
            n, sel = sets[k]
            a = np.degrees(np.arctan2(n[sel, 2], n[sel, 0]))
            h, _ = np.histogram(a, bins=self.edges, density=a.size > 0)
            self.density[k] = h.astype(float)
        again = self._recontacts(d, opened, st, pairs)
        self.recontact = {}
        for k in ("births", "short_births", "long_births"):
            sel = sets[k][1] & np.isfinite(again)
            m = int(sel.sum())
            p = float(again[sel].mean()) if m else math.nan
            self.recontact[k] = Fitted(p, math.sqrt(p * (1 - p) / m) if m else math.nan)
        self.turning = self.turning_affine = math.nan
        self.turning_ratio = NAN
        if rate is not None and dead.any():
            a0 = np.arctan2(n0[:, 2], n0[:, 0])
            turned = np.arctan2(n1[:, 2], n1[:, 0]) - a0
            gamma = rate * d
            affine = np.arctan2(n0[:, 2], n0[:, 0] + gamma * n0[:, 2]) - a0
            w = n0[:, 0] ** 2 + n0[:, 2] ** 2
            self.turning = math.degrees(float(np.mean(turned[dead])))
            self.turning_affine = math.degrees(float(np.mean(affine[dead])))

            def ratio(sel: np.ndarray) -> float:
                den = float(np.sum((w * affine)[sel]))
                return float(np.sum((w * turned)[sel])) / den if den != 0 else math.nan

            value = ratio(dead)
            jk = np.array([ratio(dead & (block != b)) for b in range(self.blocks)])
            self.turning_ratio = Fitted(value, jackknife_se(jk) if np.isfinite(jk).all()
                                        else math.nan)  # fmt: skip
        return self

    def _recontacts(self, d: np.ndarray, opened: np.ndarray, st: np.ndarray,
                    pairs: np.ndarray | None) -> np.ndarray:  # fmt: skip
        # 1 where the pair's previous contact ended within recontact_gap, 0 where not, NaN
        # where unknown (no pair, no start, or a start too early to know the past).
        out = np.full(d.size, math.nan)
        if pairs is None or not np.isfinite(st).any():
            return out
        pr = np.asarray(pairs).astype(np.int64)
        known = (pr >= 0) & np.isfinite(st)
        idx = np.flatnonzero(known)
        order = idx[np.lexsort((st[idx], pr[idx]))]
        same = pr[order][1:] == pr[order][:-1]
        prev_end = (st + d)[order][:-1]  # the first sample the earlier contact was gone
        prev_closed = ~opened[order][:-1]
        gap = st[order][1:] - prev_end
        hit = np.zeros(order.size, bool)
        hit[1:] = same & prev_closed & (gap <= self.recontact_gap + 1e-9)
        late = st[order] >= np.nanmin(st) + self.recontact_gap - 1e-9
        out[order[late]] = hit[late]
        return out

    def _blocks(self, starts: np.ndarray) -> np.ndarray:
        # Spans of start time where known, else spans of the file's order (closed contacts
        # come in the order they ended).
        if np.isfinite(starts).any():
            return time_blocks(np.where(np.isfinite(starts), starts, np.nanmax(starts)),
                               self.blocks)  # fmt: skip
        return np.arange(starts.size) * self.blocks // max(starts.size, 1)

    def _fabric(self, n: np.ndarray, sel: np.ndarray,
              block: np.ndarray) -> tuple[Fitted, Fitted, int]:  # fmt: skip
        angle, aniso = _fabric_axis(n[sel])
        if not math.isfinite(angle):
            return NAN, NAN, 0
        jk = [_fabric_axis(n[sel & (block != b)]) for b in range(self.blocks)]
        a, s = np.array([x[0] for x in jk]), np.array([x[1] for x in jk])
        if not (np.isfinite(a).all() and np.isfinite(s).all()):
            return Fitted(angle, math.nan), Fitted(aniso, math.nan), int(sel.sum())
        return (Fitted(angle, jackknife_se(_wrapped(a, angle))),
                Fitted(aniso, jackknife_se(s)), int(sel.sum()))  # fmt: skip

    def rows(self) -> list[dict[str, Any]]:
        """One row per angle bin, for ``contact_orientation.csv``."""
        lo, hi = self.edges[:-1], self.edges[1:]
        return [{"angle_lo": lo[b], "angle_hi": hi[b],
                 **{k: v[b] for k, v in self.density.items()}} for b in range(lo.size)]

    def to_dict(self) -> dict[str, Any]:
        axes = {}
        for k, (angle, aniso, count) in self.axes.items():
            axes.update({**angle.items(f"{k}.axis"), **aniso.items(f"{k}.anisotropy"),
                         f"{k}.n": count})  # fmt: skip
        return {"layer": list(self.layer), "n_births": self.n_births, "n_deaths": self.n_deaths,
                "median": self.median, "shear_rate": self.shear_rate, **axes,
                "turning": self.turning, "turning_affine": self.turning_affine,
                **self.turning_ratio.items("turning_ratio"),
                **{k2: v for k, f in self.recontact.items()
                   for k2, v in f.items(f"{k}.recontact").items()}}  # fmt: skip

    def plot(self, ax: Any = None) -> Any:
        """The densities of the in-plane angle at birth and death, with the axes of the
        shear."""
        ax = self._axis(ax)
        mid = 0.5 * (self.edges[:-1] + self.edges[1:])
        for k, style in (("births", "C0-"), ("deaths", "C3-"), ("long_births", "C0--"),
                         ("long_deaths", "C3--")):  # fmt: skip
            ax.plot(mid, self.density[k], style, label=k.replace("_", " "))
        for a, what in ((45.0, "extension"), (135.0, "compression")):
            ax.axvline(a, color="0.6", lw=0.8, ls=":")
            ax.text(a, 0.02, what, ha="center", va="bottom", fontsize=7,
                    transform=ax.get_xaxis_transform())  # fmt: skip
        ax.set_xlabel("angle of the normal in the x-z plane [deg from the flow direction]")
        ax.set_ylabel("probability density [1/deg]")
        ax.legend(fontsize=8)
        return ax


@dataclass
class FabricProfile(Analysis):
    """The touching contacts' fabric by height against the contact stress (beyond the paper).

    Per bin of the profile (its windows' fabric columns, ``profiles.csv`` since 2026-12-23: the
    touching contacts by their midpoint's bin): contacts per d^3, and the fabric <n n>'s major
    axis [deg from the flow direction towards +z] and
    anisotropy f = (l+ - l-) / (l+ + l-) in the x-z plane (:func:`_fabric_axis`); beside them
    the contact stress's (eq. 8's contact part, its symmetric part) most compressive axis and
    ratio s = (s1 - s2) / (s1 + s2) in the same plane. Over the flowing layer (the base's top
    to the plug's edge h - w): the fabric of all its contacts, the mean contact stress, their
    axes' difference and ``share`` = f / s. Were every contact to carry the same normal force
    and no tangential one, the contact stress would be the fabric times a constant and share
    would be 1; the stress-force-fabric relation (Rothenburg and Bathurst 1989: s = (a_c + a_n
    + a_t) / 2 to first order, f = a_c / 2) reads the rest as the forces' anisotropies.
    Errors are jackknives over the profile's windows (the stress's own error is not in them);
    the analysis widens them with the jackknife over sixths of the averaging window and the
    scatter over earlier stretches of the same flow (``results.JACKKNIFE_ERRORS``), as for the
    flow's fits.

    Where the profile has the stress's parts (``sxx_n`` ...: the normal forces alone, and
    those of the pairs in the cohesive gap), the layer's s splits along the stress's axis into
    ``stress_touching_normal`` (the touching pairs' normal forces), ``stress_tangential`` and
    ``stress_gap`` (the gap's pull), each a projection of its part's deviator over the contact
    pressure: they sum to s. ``normal_forces`` = stress_touching_normal - f is what the
    touching normal forces' own anisotropy adds to the fabric's; ``pressure_gap`` the gap's
    share of the contact pressure (negative: a pull).

    ``from_profile(profile, plug_thickness=0)``: the averaged :class:`Profile` and w [d].
    ``compute(table, base_top, profile=None, plug_thickness=0)``: a run's own
    ``contact_fabric.csv`` from before 2026-12-23 (the fabric over the lifetimes' span, in
    blocks of time; contacts per sample per bin), the base's top [d from the bottom of the
    base], the window's :class:`Profile` and w [d]."""

    z = result("the bins' centres [d from the top of the base]")
    contacts = result("contacts per d^3 per bin (per sample per bin from a contact_fabric.csv)")
    axis = result("the fabric's major axis per bin [deg]")
    anisotropy = result("its anisotropy per bin (1)")
    stress_axis = result("the contact stress's most compressive axis per bin [deg] (NaN: none)")
    stress_ratio = result("its ratio (s1 - s2) / (s1 + s2) per bin (1)")
    layer = result("the flowing layer (lo, hi) [d from the top of the base]")
    layer_axis = result("the layer's fabric axis (Fitted) [deg]")
    layer_anisotropy = result("the layer's fabric anisotropy (Fitted)")
    layer_stress_axis = result("the layer's contact stress axis [deg]")
    layer_stress_ratio = result("the layer's contact stress ratio (1)")
    misalignment = result("fabric axis - stress axis (Fitted) [deg], within +-90")
    share = result("f / s (Fitted): the fabric's part of the stress's anisotropy")
    parts = result("dict: stress_touching_normal, stress_tangential, stress_gap, "
                   "normal_forces, pressure_gap (1; empty without the profile's parts)")

    def compute(self, table: dict[str, np.ndarray], base_top: float,
                profile: Profile | None = None,
                plug_thickness: float = 0.0) -> FabricProfile:  # fmt: skip
        cols = ("count", "nn_xx", "nn_zz", "nn_xz")
        need = ("block", "samples", "z_lo", "z_hi", *cols)
        missing = [k for k in need if k not in table]
        if missing:
            raise ValueError(f"FabricProfile: the table lacks {missing}")
        block = np.asarray(table["block"]).astype(np.int64)
        zc = 0.5 * (np.asarray(table["z_lo"]) + np.asarray(table["z_hi"])) - base_top
        bins, k = np.unique(zc, return_inverse=True)
        nb, nk = int(block.max()) + 1 if block.size else 0, bins.size
        # (block, bin, [count, xx, zz, xz]) and each block's samples
        sums = np.zeros((nb, nk, len(cols)))
        for c, name in enumerate(cols):
            np.add.at(sums[:, :, c], (block, k), np.asarray(table[name], float))
        samples = np.zeros(nb)
        np.maximum.at(samples, block, np.asarray(table["samples"], float))
        return self._compute(sums, samples, bins, profile, plug_thickness)

    def from_profile(self, profile: Profile, plug_thickness: float = 0.0) -> FabricProfile:
        fabric = profile.extra.get("fabric_windows")
        if fabric is None:
            raise ValueError("FabricProfile: the profile has no fabric (profiles.csv before "
                             "2026-12-23, or a window without it)")
        f = np.asarray(fabric, float)
        return self._compute(f, np.ones(f.shape[0]), profile.z, profile, plug_thickness)

    def _compute(self, sums: np.ndarray, samples: np.ndarray, bins: np.ndarray,
                 profile: Profile | None, plug_thickness: float) -> FabricProfile:  # fmt: skip
        # sums: (block, bin, [count, xx, zz, xz]); samples: each block's; bins: z [d]
        nb, nk = sums.shape[:2]
        self.z = bins
        total = sums.sum(axis=0)

        def fabric(t: np.ndarray) -> tuple[float, float]:
            # The normals' mean tensor is the sums over the count.
            return _tensor_axis(*(t[1:] / t[0])) if t[0] > 0 else (math.nan, math.nan)

        per = [fabric(total[b]) for b in range(nk)]
        self.axis = np.array([a for a, _ in per])
        self.anisotropy = np.array([f for _, f in per])
        self.contacts = total[:, 0] / max(samples.sum(), 1.0)
        self.stress_axis = np.full(nk, math.nan)
        self.stress_ratio = np.full(nk, math.nan)
        hi = math.inf
        stress = None
        if profile is not None and all(c in profile.extra for c in CONTACT_STRESS):
            e = profile.extra
            sxz = 0.5 * (e["sxz_c"] + e["szx_c"])
            stress = tuple(np.interp(bins, profile.z, a) for a in (e["sxx_c"], e["szz_c"], sxz))
            inside = (bins >= profile.z.min() - 0.5) & (bins <= profile.z.max() + 0.5)
            for b in np.flatnonzero(inside):
                # Compression positive (eq. 8): the major axis is the most compressive.
                self.stress_axis[b], self.stress_ratio[b] = _tensor_axis(
                    stress[0][b], stress[1][b], stress[2][b])  # fmt: skip
        if profile is not None:
            hi = free_surface(profile)[0] - plug_thickness
        self.layer = (0.0, hi)
        lay = (bins >= 0.0) & (bins <= hi)
        value = fabric(total[lay].sum(axis=0))
        jk = np.array([fabric((total - sums[b])[lay].sum(axis=0)) for b in range(nb)]) \
            if nb >= 2 else np.zeros((0, 2))  # fmt: skip

        def err(x: np.ndarray, wrap: float | None = None) -> float:
            if x.shape[0] < 2 or not np.isfinite(x).all():
                return math.nan
            return jackknife_se(_wrapped(x, wrap) if wrap is not None else x)

        self.layer_axis = Fitted(value[0], err(jk[:, 0], value[0]) if jk.size else math.nan)
        self.layer_anisotropy = Fitted(value[1], err(jk[:, 1]) if jk.size else math.nan)
        self.layer_stress_axis = self.layer_stress_ratio = math.nan
        self.misalignment = self.share = NAN
        self.parts = {}
        if stress is not None and lay.any() and math.isfinite(hi):
            inside = (profile.z >= 0.0) & (profile.z <= hi)
            c = (float(e["sxx_c"][inside].mean()), float(e["szz_c"][inside].mean()),
                 float(sxz[inside].mean()))  # fmt: skip
            self.layer_stress_axis, self.layer_stress_ratio = _tensor_axis(*c)
            sa, sr = self.layer_stress_axis, self.layer_stress_ratio
            mis = float(_wrapped(np.array([value[0]]), sa)[0])
            self.misalignment = Fitted(mis, self.layer_axis.err)
            share_jk = jk[:, 1] / sr if jk.size else np.zeros(0)
            self.share = Fitted(value[1] / sr, err(share_jk) if share_jk.size else math.nan)
            if all(k in e for k in STRESS_PARTS):
                self.parts = self._parts(e, inside, c, value[1])
        return self

    def _parts(self, e: dict[str, np.ndarray], inside: np.ndarray,
               c: tuple[float, float, float], f: float) -> dict[str, float]:  # fmt: skip
        # Each part's in-plane deviator projected on the contact stress's (c: the layer's
        # mean xx, zz, symmetrised xz) major axis, over the contact pressure: the projections
        # add up to the contact stress's own ratio.
        def mean(k: str) -> float:
            return float(np.mean(e[k][inside]))

        n = (mean("sxx_n"), mean("szz_n"), mean("sxz_n"))
        g = (mean("sxx_g"), mean("szz_g"), mean("sxz_g"))
        pressure = 0.5 * (c[0] + c[1])
        if not (pressure > 0 and all(map(math.isfinite, (*n, *g)))):
            return {}
        two = math.radians(2.0 * self.layer_stress_axis)

        def proj(t: tuple[float, float, float]) -> float:
            return (0.5 * (t[0] - t[1]) * math.cos(two) + t[2] * math.sin(two)) / pressure

        touching = proj(n) - proj(g)
        return {"stress_touching_normal": touching, "stress_tangential": proj(c) - proj(n),
                "stress_gap": proj(g), "normal_forces": touching - f,
                "pressure_gap": 0.5 * (g[0] + g[1]) / pressure}

    def rows(self) -> list[dict[str, Any]]:
        """One row per bin, for ``analysis/contact_fabric.csv``."""
        keys = ("z", "contacts", "axis", "anisotropy", "stress_axis", "stress_ratio")
        return [{k: getattr(self, k)[b] for k in keys} for b in range(self.z.size)]

    def to_dict(self) -> dict[str, Any]:
        return {"layer": list(self.layer), **self.layer_axis.items("axis"),
                **self.layer_anisotropy.items("anisotropy"),
                "stress_axis": self.layer_stress_axis, "stress_ratio": self.layer_stress_ratio,
                **self.misalignment.items("misalignment"), **self.share.items("share"),
                **self.parts}  # fmt: skip

    def plot(self, ax: Any = None) -> Any:
        """The fabric's anisotropy and the contact stress's ratio against height."""
        ax = self._axis(ax)
        ok = self.contacts >= 0.05 * self.contacts.max()  # not the surface's few
        ax.plot(self.anisotropy[ok], self.z[ok], "C0o-", ms=3, label="fabric f")
        ax.plot(self.stress_ratio[ok], self.z[ok], "C3s--", ms=3, label="contact stress s")
        if math.isfinite(self.layer[1]):
            ax.axhline(self.layer[1], color="r", ls="--", lw=1, label="plug edge h - w")
        ax.set_xlabel("anisotropy in the x-z plane (1)")
        ax.set_ylabel("z above the base [d]")
        ax.legend(fontsize=8)
        return ax
