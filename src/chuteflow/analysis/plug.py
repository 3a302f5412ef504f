"""The plug (SPEC §7, eq. 11): its thickness from the shear rate, its density step, its
history, and the errors of the summary from the window's blocks (jackknife) and from
the wander between windows."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import curve_fit
from scipy.stats import f as f_dist
from scipy.stats import t as t_dist

from ..constants import STEADY_TOL
from ..results import result
from .base import MAXFEV, Analysis, jackknife_se, linear_fit, scatter_over
from .profiles import Profile, average_windows, free_surface
from .regime import ApproachFit


def plug_eq11(A: float, l: float, theta_deg: float) -> float:
    """Eq. 11: w = A (1 - 1/e) / (l sin theta) [d] (an upper bound, paper §III.A)."""
    th = math.radians(theta_deg)
    return A * (1.0 - math.exp(-1.0)) / (l * math.sin(th)) if th > 0 else math.inf


def _step(z, lo, jump, zp, width):
    return lo + 0.5 * jump * (1.0 + np.tanh((z - zp) / width))


def shear_plug_thickness(z: np.ndarray, g: np.ndarray, h: float, inside: np.ndarray,
                         thr: float) -> float:  # fmt: skip
    """h - z_v [d]: z_v where |gdot| last falls below ``thr`` going up, between bin centres
    (linear), so that w_v, and the flowing thickness with it, moves smoothly with the
    profile rather than by whole bins."""
    if not inside.any() or not thr > 0:
        return 0.0
    top = int(np.flatnonzero(inside).max())
    for k in range(top, -1, -1):
        if g[k] >= thr:
            zv = float(z[k])
            if k < top:
                zv += float((g[k] - thr) / (g[k] - g[k + 1]) * (z[k + 1] - z[k]))
            return max(h - zv, 0.0)
    return max(h - float(z[0]), 0.0)


def _crossing_error(p: Profile, g: np.ndarray, h: float, inside: np.ndarray, thr: float,
                    w: float) -> float:  # fmt: skip
    """The error of the threshold's crossing z_v = h - w [d] from the profile's own noise: the
    shear rate's error there over its slope. The shear rate's error is its scatter between the
    windows (a plug's bins move together, so their v_x errors do not add), else from the bins'
    v_x errors; without either, a bin over sqrt(12) (a place known to within a bin)."""
    z = p.z
    within_a_bin = float(np.median(np.diff(z))) / math.sqrt(12.0)
    wins = p.extra.get("vx_windows")
    has_noise = (wins is not None and len(wins) > 1) or p.vx_err is not None
    if not (has_noise and inside.any() and thr > 0 and w > 0 and z.size >= 4):
        return within_a_bin
    k = int(np.clip(np.searchsorted(z, h - w) - 1, 1, len(z) - 3))
    span = float(z[k + 1] - z[k - 1])
    if wins is not None and len(wins) > 1:
        gk = (wins[:, k + 1] - wins[:, k - 1]) / span
        g_err = float(np.std(gk, ddof=1)) / math.sqrt(len(gk))
    else:
        g_err = math.hypot(p.vx_err[k - 1], p.vx_err[k + 1]) / span
    slope = abs(float(g[k + 1] - g[k])) / float(z[k + 1] - z[k])
    if not (math.isfinite(g_err) and slope > 0):
        return within_a_bin
    return min(g_err / slope, float(z[-1] - z[0]))


@dataclass
class PlugFinder(Analysis):
    """The plug interface (SPEC §7).

    From the volume fraction: a smooth step phi = lo + jump (1 + tanh((z - z_p)/width)) / 2 fitted
    between 2 d above the base and 1.5 d below the surface; w = h_surface - z_p, uncertainty from
    the step width and the fit. The step counts as resolved if the jump exceeds three times its
    error, the step's height is known to 2 d, the step fits better than a straight line
    (F-test, p < 0.01: a gradient is not a plug), and the shear rate at z_p is at most half its
    maximum (a plug rides on the flowing layer: a density change inside the sheared layer, such
    as the looser layer by the rough base, is not its interface). From the velocity: z_v is the
    lowest height above which the shear rate stays below ``rate_frac`` of its maximum (found
    between bin centres); w_v = h_surface - z_v, uncertain by half its change between half and
    twice ``rate_frac`` (at least half a bin): a rigid plug's edge is sharp, a creeping one's
    is not. ``plug_thickness`` is the phi-based value where the step is resolved, else the
    velocity-based one (``method`` says which).

    ``plug_thickness_err`` is the error of the interface's place: the step fit's error of z_p,
    or the crossing's from the shear rate's noise (:func:`_crossing_error`); the jackknife
    over the windows and the scatter between stretches widen it (``JACKKNIFE_ERRORS``). How
    sharp the edge is, a property of the plug and not an error, is ``plug_edge`` (the step's
    width, or the velocity plug's half range): the replicates showed it 4 to 11 times the
    scatter of w between realisations.
    """

    rate_frac: float = 0.1
    plug_thickness = result("w [d]")
    plug_thickness_err = result("the error of its interface's place [d]")
    plug_edge = result("how wide the interface is [d]")
    method = result("'volume_fraction_step' or 'shear_rate'")
    phi_step = result("the step fit's parameters (dict; 'resolved' 0 or 1)")
    velocity_plug = result("w_v [d], from the shear rate")
    velocity_plug_range = result("(w_v, w_v) [d] at half and twice ``rate_frac``")
    surface_height = result("h [d], the free surface (free_surface)")

    def compute(self, p: Profile) -> PlugFinder:
        h, phi_bulk = free_surface(p)
        self.surface_height = h
        sel = (p.z > 2.0) & (p.z < h - 1.5)
        self.phi_step = {"resolved": 0.0}
        g = np.abs(p.shear_rate())
        inside = p.z < h - 0.5
        gmax = float(g[inside].max()) if inside.any() else 0.0
        if sel.sum() >= 6:
            z, phi = p.z[sel], p.phi[sel]
            try:
                p0 = (phi[: len(phi) // 2].mean(), 0.02, 0.5 * (z[0] + z[-1]), 2.0)
                bounds = ([0, -0.5, z[0], 0.3], [1, 0.5, z[-1], 0.5 * (z[-1] - z[0])])
                popt, pcov = curve_fit(_step, z, phi, p0=p0, bounds=bounds, maxfev=MAXFEV)
                err = np.sqrt(np.diag(pcov))
                # A step, not noise or a gentle gradient: the jump at 3 sigma, its place
                # known to 2 d, and a better fit than a straight line (F-test, p < 0.01).
                rss_step = float(np.sum((phi - _step(z, *popt)) ** 2))
                lin = np.polyval(np.polyfit(z, phi, 1), z)
                rss_lin = float(np.sum((phi - lin) ** 2))
                dof = len(z) - 4
                f_stat = ((rss_lin - rss_step) / 2) / (rss_step / dof) if rss_step > 0 else np.inf
                p_line = float(f_dist.sf(f_stat, 2, dof)) if dof > 0 else 1.0
                g_step = float(np.interp(popt[2], p.z, g)) / gmax if gmax > 0 else 0.0
                resolved = bool(np.isfinite(err).all() and popt[1] > 3 * err[1]
                                and err[2] < 2.0 and p_line < 0.01 and g_step <= 0.5)  # fmt: skip
                self.phi_step = {
                    "phi_below": float(popt[0]), "jump": float(popt[1]),
                    "jump_err": float(err[1]), "z_p": float(popt[2]), "z_p_err": float(err[2]),
                    "width": float(popt[3]), "p_straight_line": p_line,
                    "shear_rate_at_step": g_step, "resolved": float(resolved),
                }  # fmt: skip
            except (RuntimeError, ValueError):
                pass
        self.velocity_plug = shear_plug_thickness(p.z, g, h, inside, self.rate_frac * gmax)
        self.velocity_plug_range = tuple(shear_plug_thickness(p.z, g, h, inside, f * gmax)
                                         for f in (0.5 * self.rate_frac, 2.0 * self.rate_frac))
        if self.phi_step.get("resolved"):
            s = self.phi_step
            self.plug_thickness = h - s["z_p"]
            self.plug_thickness_err = s["z_p_err"]
            self.plug_edge = s["width"]
            self.method = "volume_fraction_step"
        else:
            self.plug_thickness = self.velocity_plug
            lo, hi = self.velocity_plug_range
            self.plug_thickness_err = _crossing_error(p, g, h, inside, self.rate_frac * gmax,
                                                      self.velocity_plug)
            # A rigid plug's shear rate falls to zero within a bin, a creeping one's over
            # several d.
            self.plug_edge = max(0.5 * (hi - lo), 0.5 * float(np.median(np.diff(p.z))))
            self.method = "shear_rate"
        return self

    def to_dict(self) -> dict[str, Any]:
        return {"surface_height": self.surface_height, "plug_thickness": self.plug_thickness,
                "plug_thickness_err": self.plug_thickness_err, "plug_edge": self.plug_edge,
                "plug_method": self.method,
                "plug_thickness_velocity": self.velocity_plug,
                "plug_thickness_velocity_range": list(self.velocity_plug_range),
                "plug_phi_step": self.phi_step}

    def plot(self, ax: Any = None) -> Any:
        """The free surface and the plug's interface as horizontal lines (z up)."""
        ax = self._axis(ax)
        ax.axhline(self.surface_height, color="k", lw=0.8, ls=":", label="free surface")
        if self.plug_thickness > 0:
            ax.axhline(self.surface_height - self.plug_thickness, color="r", lw=1, ls="--",
                       label=f"plug ({self.method})")  # fmt: skip
        return ax


@dataclass
class PlugDensity(Analysis):
    """Whether the top of the bed is denser than the flow beneath it (paper §III.A: the plug is
    ~4 % denser than the sheared layer below it, which shear dilates).

    Compares the mean phi over the top layer, from the velocity plug's interface z_v = h - w_v up
    to h - 1.5 d (phi falls off within ~1.5 d of the free surface h), with the mean over the layer
    of the same thickness just below it. The layers are at least ``min_layer`` d thick, so a bed
    without a plug (A = 0) gets the same test, and the lower one stays 2 d above the base.

    The error of the jump has two parts, added in quadrature: in time, the standard error over
    ``blocks`` consecutive blocks of windows (windows close in time are correlated, so blocks of
    them are averaged first); in space, the bin-to-bin scatter of the mean phi within each layer
    over the root of its bins. The second is needed because a plug moves as a solid: its
    packing's layering is frozen into the bins, and no time average removes it.
    """

    min_layer: float = 3.0
    blocks: int = 5
    phi_top = result("mean phi of the top layer")
    phi_below = result("mean phi of the layer below")
    jump = result("phi_top - phi_below")
    jump_err = result("its standard error")
    layers = result("(bottom, boundary, top) of the two layers [d]")
    error_from = result("what the error is made of (text)")

    @property
    def significance(self) -> float:
        """jump / jump_err (a denser top at 3 or more)."""
        return self.jump / self.jump_err if self.jump_err > 0 else math.nan

    def compute(self, p: Profile, surface_height: float, velocity_plug: float) -> PlugDensity:
        self.phi_top = self.phi_below = self.jump = self.jump_err = math.nan
        self.layers = (math.nan, math.nan, math.nan)
        self.error_from = ""
        top = surface_height - 1.5
        room = 0.5 * (top - 2.0)
        if room <= 0.5:
            return self  # a bed too thin for two layers
        L = min(max(velocity_plug - 1.5, self.min_layer), room)
        mid, lo = top - L, top - 2.0 * L
        self.layers = (lo, mid, top)
        up = (p.z >= mid) & (p.z < top)
        dn = (p.z >= lo) & (p.z < mid)
        if up.sum() < 2 or dn.sum() < 2:
            return self  # under two bins a layer: no mean with an error
        self.phi_top = float(p.phi[up].mean())
        self.phi_below = float(p.phi[dn].mean())
        self.jump = self.phi_top - self.phi_below
        err_space = math.hypot(p.phi[up].std(ddof=1) / math.sqrt(up.sum()),
                               p.phi[dn].std(ddof=1) / math.sqrt(dn.sum()))  # fmt: skip
        stack = p.extra.get("phi_windows")
        nb = min(self.blocks, 0 if stack is None else stack.shape[0])
        err_time = 0.0
        self.error_from = "bin scatter in the layers"
        if nb >= 3:
            per = np.array([b[:, up].mean() - b[:, dn].mean()
                            for b in np.array_split(stack, nb)])  # fmt: skip
            err_time = float(per.std(ddof=1) / math.sqrt(nb))
            self.error_from += f" and the spread of {nb} blocks of windows"
        self.jump_err = math.hypot(err_space, err_time)
        return self

    def to_dict(self) -> dict[str, Any]:
        return {"phi_top": self.phi_top, "phi_below": self.phi_below, "jump": self.jump,
                "jump_err": self.jump_err, "significance": self.significance,
                "relative_jump": self.jump / self.phi_below if self.phi_below > 0 else math.nan,
                "layers": list(self.layers), "error_from": self.error_from}  # fmt: skip


@dataclass
class JackknifeErrors(Analysis):
    """Errors of the numbers fitted to a time-averaged profile from a delete-one-block
    jackknife over its windows. The windows averaged are cut into ``blocks`` consecutive
    blocks; each number is measured again on the average of all windows but one block's, and
    its standard error is sqrt((n - 1) / n * sum (x_i - mean x)^2) over the n blocks.

    A fit's covariance takes the profile's windows as independent (``vx_err`` is their scatter
    over sqrt(n)), but the shape of a flowing layer's profile wanders over tens of tau: in
    25 tau windows of one steady run (30 deg, A = 0.1) Omega(h/4) ranged over 1.7-8.2 against
    fit errors of 0.25-2.7 (reports/laptop/README.md). Blocks of ~10 tau see a wander faster
    than a block (tested: 0.74 of the true scatter where the fit's error gave 0.08); a slower
    one they see in part only (a third, for a wander over 1.5 blocks).

    ``drift``: how much each number changed across the averaged span, a straight line through
    the blocks' pseudo-values n x - (n - 1) x_(i) (each close to the number of block i alone)
    against time, with its standard error from the line's residuals. A flow whose KE has
    levelled can still carry a flowing layer whose law moves: on the laptop's 10 x 10 x 24 d
    beds beta and kappa traded off by 40 % within single 60-95 tau windows (reports/laptop)."""

    blocks: int = 6
    errors = result("{key: jackknife standard error} of each number measured on every block")
    values = result("{key: [the number without block i]}")
    block_time = result("mean length of a block [tau]")
    drift = result("{key: (change across the span, its standard error)} (needs 3+ blocks)")

    def compute(self, prof: dict[str, np.ndarray], t_from: float, base_top: float,
                measure: Any, t_to: float = math.inf,
                whole: dict[str, Any] | None = None) -> JackknifeErrors:  # fmt: skip
        """``prof``: ``profiles.csv`` as read; the windows ending in (t_from, t_to] [tau];
        ``measure``: Profile -> {key: number} (NaN or None where it could not be measured);
        ``whole``: its numbers on all those windows, where the caller has them (else they are
        measured here, for the drift)."""
        if self.blocks < 2:
            raise ValueError(f"JackknifeErrors: blocks = {self.blocks}; it must be >= 2")
        sel = (prof["t_end"] > t_from + 1e-9) & (prof["t_end"] <= t_to + 1e-9)
        wins = np.unique(prof["window"][sel])
        self.errors, self.values, self.drift, self.block_time = {}, {}, {}, math.nan
        if wins.size < 2 * self.blocks:  # a block of one window says nothing about time
            return self
        t = prof["t_end"][sel]
        self.block_time = float(t.max() - prof["t_start"][sel].min()) / self.blocks

        def measured(keep: np.ndarray) -> dict[str, Any]:
            try:
                return measure(average_windows({k: v[keep] for k, v in prof.items()},
                                               -math.inf, base_top))  # fmt: skip
            except (ValueError, RuntimeError, AssertionError):  # a fit that failed
                return {}

        parts = np.array_split(wins, self.blocks)
        rows = [measured(sel & ~np.isin(prof["window"], block)) for block in parts]
        if self.blocks < 3:
            whole = {}
        elif whole is None:
            whole = measured(sel)
        centre = np.array([prof["t_end"][np.isin(prof["window"], b)].mean() for b in parts])
        n = len(rows)
        for key in sorted(set().union(*rows)):
            x = np.array([math.nan if r.get(key) is None else r[key] for r in rows], float)
            if np.all(np.isfinite(x)):
                self.values[key] = x.tolist()
                self.errors[key] = jackknife_se(x)
                w = whole.get(key)
                if w is not None and math.isfinite(w):
                    self.drift[key] = _drift(centre, n * w - (n - 1) * x,
                                             self.block_time * n)  # fmt: skip
        return self


@dataclass
class WindowScatter(Analysis):
    """The numbers of an averaging window measured again on the earlier stretches of the
    window's length of the same levelled flow: their scatter is how far the window's numbers
    could lie from the flow's, wander slower than the window included, which neither the
    fits' errors nor the jackknife within the window can see (on the laptop's beds Omega moved
    by up to 2.7 of its errors from one 95 tau window to the next, reports/laptop).

    Stretches run back from the window's start, each as long as the window, while the approach
    fit's curve (:meth:`ApproachFit.longest_curve`) over the stretch lies within ``tol`` of its
    value over the window: a stretch of a flow still approaching is a different flow, not a
    sample of this one. ``sd``: each number's standard deviation over the window and those
    stretches (n - 1 degrees of freedom; NaN under ``min_stretches``), the error of one
    window's value as an estimate of the flow's."""

    tol: float = STEADY_TOL
    max_stretches: int = 12
    min_stretches: int = 3
    stretches = result("(t0, t1) [tau] of each stretch measured, the window first")
    values = result("{key: [the number on each stretch]} (NaN where a fit failed)")
    sd = result("{key: standard deviation over the stretches}")

    def compute(self, prof: dict[str, np.ndarray], approach: ApproachFit, base_top: float,
                measure: Any, window_values: dict[str, Any]) -> WindowScatter:  # fmt: skip
        """``prof``: ``profiles.csv`` as read; ``approach`` fitted on the flow's KE with its
        window; ``measure``: Profile -> {key: number}; ``window_values``: those numbers on the
        window itself."""
        if not (self.tol > 0 and self.max_stretches >= 1 and self.min_stretches >= 2):
            raise ValueError(f"WindowScatter: tol = {self.tol} (> 0), max_stretches = "
                             f"{self.max_stretches} (>= 1), min_stretches = "
                             f"{self.min_stretches} (>= 2)")
        w0, w1 = approach.window
        length = w1 - w0
        self.stretches, self.values, self.sd = [(w0, w1)], {}, {}
        if not length > 0:
            return self
        first = float(prof["t_start"].min())
        while len(self.stretches) < self.max_stretches:
            b = self.stretches[-1][0]
            a = b - length
            if a < first - 1e-9 or not approach.holds_level(a, b, self.tol):
                break
            self.stretches.append((a, b))
        rows = [dict(window_values)]
        for a, b in self.stretches[1:]:
            try:
                rows.append(measure(average_windows(prof, a, base_top, t_to=b)))
            except (ValueError, RuntimeError, AssertionError):  # a fit that failed
                rows.append({})
        self.values, self.sd = scatter_over(rows, window_values, self.min_stretches)
        return self

    def to_dict(self) -> dict[str, Any]:
        return {"n": len(self.stretches), "stretches": [list(s) for s in self.stretches],
                "sd": dict(self.sd)}


def _drift(t: np.ndarray, y: np.ndarray, span: float) -> tuple[float, float]:
    # The change of a least-squares line through (t, y) over ``span``, and its standard
    # error from the residuals (n - 2 degrees of freedom).
    X = np.column_stack([t - t.mean(), np.ones(t.size)])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    res = y - X @ coef
    s2 = float(res @ res) / max(t.size - 2, 1)
    return float(coef[0] * span), float(math.sqrt(s2 / float(X[:, 0] @ X[:, 0])) * span)


@dataclass
class PlugHistory(Analysis):
    """The plug through time, for flows that are still developing (SPEC §9: plugs at small sizes
    grow for hundreds of tau).

    Per block of ``block`` tau of profile windows: the free surface, the velocity plug (as
    :class:`PlugFinder`), the top layer's density contrast (:class:`PlugDensity`) and the mean
    v_x of the bed. ``growth_rate`` is the least-squares slope dw/dt of the velocity plug over
    the blocks that end in (``t_from``, ``t_to``] (the regime's window), with its error: a plug
    whose thickness has settled has a rate within error of zero. A window holds few blocks (6
    of 10 tau in 60 tau: 4 degrees of freedom), so the slope's standard error is widened to
    where +-2 errors hold 95.45 % of Student's t (x 1.43 at 4 dof): the five seeds of the quick
    job scattered by 2.2 times the bare standard error.
    """

    block: float = 10.0
    rows = result("one dict per block (the keys of plug_history.csv)")
    growth_rate = result("dw_v/dt [d/tau]")
    growth_rate_err = result("its standard error [d/tau]")
    fit_window = result("(t0, t1) of the blocks fitted [tau]")

    def compute(self, prof: dict[str, np.ndarray], base_top: float,
                t_from: float = -math.inf, t_to: float = math.inf) -> PlugHistory:  # fmt: skip
        if not self.block > 0:
            raise ValueError(f"PlugHistory: block = {self.block} tau; it must be > 0")
        t0, t1 = float(prof["t_start"].min()), float(prof["t_end"].max())
        edges = np.arange(t0, t1 + 1e-9, self.block)
        if edges[-1] < t1 - 1e-9:
            edges = np.append(edges, t1)
        ends = np.unique(prof["t_end"])
        self.rows = []
        self.growth_rate = self.growth_rate_err = math.nan
        self.fit_window = (math.nan, math.nan)
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            if ((ends > lo + 1e-9) & (ends <= hi + 1e-9)).sum() < 2:
                continue
            p = average_windows(prof, lo, base_top, t_to=hi)
            plug = PlugFinder().compute(p)
            dens = PlugDensity(blocks=int(p.extra["n_windows"])).compute(
                p, plug.surface_height, plug.velocity_plug)
            bed = (p.z > 0) & (p.z < plug.surface_height)
            self.rows.append({
                "t_start": float(p.extra["t_span"][0]), "t_end": float(p.extra["t_span"][1]),
                "surface_height": plug.surface_height,
                "plug_thickness_velocity": plug.velocity_plug,
                "phi_top": dens.phi_top, "phi_below": dens.phi_below, "phi_jump": dens.jump,
                "phi_jump_err": dens.jump_err, "vx_mean": float(p.vx[bed].mean()),
            })  # fmt: skip
        fit = [r for r in self.rows if t_from + 1e-9 < r["t_end"] <= t_to + 1e-9]
        if len(fit) >= 3:
            t = np.array([0.5 * (r["t_start"] + r["t_end"]) for r in fit])
            w = np.array([r["plug_thickness_velocity"] for r in fit])
            coef, e, _ = linear_fit(np.column_stack([t, np.ones_like(t)]), w)
            self.growth_rate = float(coef[0])
            self.growth_rate_err = float(e[0]) * t_dist.ppf(0.97725, len(fit) - 2) / 2.0
            self.fit_window = (float(fit[0]["t_start"]), float(fit[-1]["t_end"]))
        return self

    def to_dict(self) -> dict[str, Any]:
        return {"block": self.block, "growth_rate": self.growth_rate,
                "growth_rate_err": self.growth_rate_err, "fit_window": list(self.fit_window),
                "blocks": len(self.rows)}  # fmt: skip
