"""The paper's analysis (SPEC §7) on time-averaged profiles: regime, free surface, plug, eq. 11,
Bagnold and modified-Bagnold fits, Omega, and the rheology from the measured stress.

All lengths in d, times in tau, velocities in sqrt(g d), stresses in m g / d^2. Heights ``z`` in a
:class:`Profile` are measured from the top of the base (the bottom of the flowing layer).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import curve_fit
from scipy.stats import f as f_dist

from .constants import RHO_S, STEADY_TOL
from .results import NAN, Fitted, result


class Analysis:
    """An analysis in freud's manner: parameters in the constructor, ``compute(...)`` returns
    the object, its results are properties that refuse to be read before ``compute``
    (:class:`~chuteflow.results.result`), ``to_dict()`` gives them as ``summary.json`` holds
    them and ``plot(ax)`` draws them."""

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError

    def plot(self, ax: Any = None) -> Any:
        raise NotImplementedError(f"{type(self).__name__} draws nothing")

    @staticmethod
    def _axis(ax: Any) -> Any:
        if ax is None:
            import matplotlib.pyplot as plt

            _, ax = plt.subplots()
        return ax


# --- regime ----------------------------------------------------------------------------------

#: Evaluations a least-squares fit may take from one start. The fits of real runs converge in
#: under 150 (the quick job and its A = 0 twin); a start that has not converged by then does
#: not (on a 4 d test bed, 20 000 evaluations and 10 s each, then a failure).
MAXFEV = 2000
#: KE per grain [m g d] below which a bed counts as arrested (a speed of about 0.014 sqrt(g d)).
NO_FLOW_KE = 1e-4
#: Blocks the window is cut into for the trend's error (the KE is correlated over ~1 tau).
TREND_BLOCKS = 10


def ke_trend(time: np.ndarray, ke: np.ndarray) -> tuple[float, float, float]:
    """(relative change across the span, its standard error, mean) of a KE series.

    The straight-line fit is made to the means of ``TREND_BLOCKS`` equal blocks of time, so
    that its error, from the blocks' scatter about the line, holds for a correlated series."""
    t, e = np.asarray(time, float), np.asarray(ke, float)
    mean = float(e.mean())
    span = float(t[-1] - t[0])
    nb = min(TREND_BLOCKS, t.size // 2)
    if nb >= 4 and span > 0:
        tb, eb = _means_by_block(np.minimum(((t - t[0]) / span * nb).astype(int), nb - 1), t, e)
    else:
        tb, eb = t, e
    if tb.size < 3:
        slope, err = float(np.polyfit(tb, eb, 1)[0]), math.inf
    else:
        (_, slope), (_, err), _ = linear_fit(np.column_stack([np.ones_like(tb), tb]), eb)
    if not mean > 0:
        return 0.0, 0.0, mean
    return float(slope * span / mean), float(err * span / mean), mean


@dataclass
class Regime:
    """Flow regime from the kinetic-energy series (paper §III, SPEC §5.4).

    The rule, on the final ``window_frac`` of the flow time (``relative_change`` is a
    straight-line fit's change across the window over the window's mean KE, with its error from
    :func:`ke_trend`):
    - ``no_flow`` if the mean KE per grain there is below ``NO_FLOW_KE``, or if it falls by more
      than ``tol`` (relative) across the window (the bed is stopping);
    - ``steady`` if it changes by less than ``tol``; ``settled`` adds that the change is known
      to be under ``tol`` at 2 sigma (what ``run.until = "steady"`` waits for);
    - ``unstable`` if it grows by more than that (the flow keeps accelerating).

    A run whose time ran out is judged by :meth:`at_end`, which reads a change beyond ``tol``
    against the whole flow. ``basis`` says what decided: ``"trend"`` (the window's straight
    line), ``"arrest"`` (the window's KE below ``NO_FLOW_KE``) or ``"approach"`` (the
    approach fit over the flow, :attr:`approach`).
    """

    regime: str
    relative_change: float
    ke_per_grain: float
    window: tuple[float, float]
    relative_change_err: float = 0.0
    tol: float = STEADY_TOL
    basis: str = "trend"
    approach: ApproachFit | None = field(default=None, repr=False, compare=False)
    #: (t_from [tau], relative KE change, its error) of the straight line over the flow's
    #: longest span, where :meth:`at_end` read it (the approach saw no levelling-off).
    horizon: tuple[float, float, float] | None = None

    @property
    def settled(self) -> bool:
        """Steady with no trend beyond ``tol`` at 2 sigma."""
        return bool(self.regime == "steady"
                    and abs(self.relative_change) + 2.0 * self.relative_change_err <= self.tol)

    @classmethod
    def compute(cls, time: np.ndarray, ke_per_grain: np.ndarray, window_frac: float = 0.3,
                tol: float = STEADY_TOL) -> Regime:  # fmt: skip
        t = np.asarray(time, float)
        e = np.asarray(ke_per_grain, float)
        if t.size < 3:
            raise ValueError("Regime: need at least 3 points of the kinetic-energy series")
        t0 = t[-1] - window_frac * (t[-1] - t[0])
        sel = t >= t0 - 1e-9
        if sel.sum() < 3:
            sel = np.zeros_like(sel)
            sel[-3:] = True
        tw, ew = t[sel], e[sel]
        rel, err, mean = ke_trend(tw, ew)
        if mean < NO_FLOW_KE or rel < -tol:
            regime = "no_flow"
        elif rel > tol:
            regime = "unstable"
        else:
            regime = "steady"
        return cls(regime, rel, mean, (float(tw[0]), float(tw[-1])), err, tol,
                   "arrest" if mean < NO_FLOW_KE else "trend")  # fmt: skip

    @classmethod
    def at_end(cls, time: np.ndarray, ke_per_grain: np.ndarray, window: tuple[float, float],
               tol: float = STEADY_TOL) -> Regime:  # fmt: skip
        """The end-of-run rule (``END_RULE``): the regime of a flow whose time ran out, from
        its KE series since the tilt (``time`` [tau], ``ke_per_grain`` [m g d]) and the
        averaging ``window`` (t0, t1) [tau] at its end.

        A window's straight line is not enough there: a small bed's KE wanders by 5-30 % over
        50 tau (its window-length means, :attr:`ApproachFit.wander`), so the window of a
        flow that holds its level can fall or rise by more than ``tol``. Where it does, the
        approach fit over the whole flow decides: a flow whose KE levels off above
        ``NO_FLOW_KE`` at 2 sigma is steady (the fit's state and gap say how close the window
        came), one that extrapolates to arrest has no flow, and for one that shows no
        levelling-off the straight line over the fit's longest span decides: a change beyond
        ``tol`` at 2 sigma is no flow (falling) or unstable (rising), a smaller one steady
        (the wander could make it). A flat window is read against the whole flow too where
        the fit sees no level: a creep under ``tol`` per window that the line over the flow
        finds beyond ``tol`` at 2 sigma is no flow or unstable."""
        t, e = np.asarray(time, float), np.asarray(ke_per_grain, float)
        upto = t <= window[1] + 1e-9
        sel = upto & (t >= window[0] - 1e-9)
        if sel.sum() < 3:  # as compute: the last 3 points
            sel = upto & (np.cumsum(upto[::-1])[::-1] <= 3)
        reg = cls.compute(t[sel], e[sel], window_frac=1.0, tol=tol)
        if reg.basis == "arrest":
            return reg
        a = reg.approach = ApproachFit(tol=tol).compute(t[upto], e[upto], window)
        within = abs(reg.relative_change) <= tol
        if a.state == "too_short" or (within and a.state != "no_approach"):
            return reg
        levels = a.state in ("levelled", "approaching")
        if not within:
            if levels and a.ke_inf.value - 2.0 * a.ke_inf.err > NO_FLOW_KE:
                reg.basis, reg.regime = "approach", "steady"
                return reg
            if a.state == "no_flow" or (
                    levels and a.ke_inf.value + 2.0 * a.ke_inf.err < reg.ke_per_grain):
                # falling, at 2 sigma, to a KE that cannot be told from rest
                reg.basis, reg.regime = "approach", "no_flow"
                return reg
        # No level determined (or, under a flat window, none seen): the straight line over the
        # longest span fitted decides, where it changes the KE beyond tol at 2 sigma.
        t0 = _longest(a.per_span)["t_from"]
        far = upto & (t >= t0 - 1e-9)
        rel, err, _ = ke_trend(t[far], e[far])
        reg.horizon = (float(t0), rel, err)
        if abs(rel) - 2.0 * err > tol:
            reg.basis, reg.regime = "approach", "unstable" if rel > 0 else "no_flow"
        elif not within:
            reg.basis, reg.regime = "approach", "steady"  # a trend its wander could make
        return reg

    def to_dict(self) -> dict[str, object]:
        return {"relative_ke_change_over_window": self.relative_change,
                "relative_ke_change_err": self.relative_change_err,
                "ke_per_grain": self.ke_per_grain, "window": list(self.window),
                "settled": self.settled, "basis": self.basis,
                "reason": self.reason()}  # fmt: skip

    def reason(self) -> str:
        """The verdict in words: the window's KE change, and what the whole flow said where
        it decided."""
        out = (f"{self.regime}: KE change {self.relative_change:+.3f} +- "
               f"{self.relative_change_err:.3f} over the window")
        if self.basis == "arrest":
            return f"{out}; KE per grain {self.ke_per_grain:.3g} below {NO_FLOW_KE:g}"
        if self.basis != "approach" or self.approach is None:
            return out
        a = self.approach
        if self.horizon is not None:
            t0, rel, err = self.horizon
            beyond = "beyond" if abs(rel) - 2.0 * err > self.tol else "not beyond"
            what = (f"shows no level it tends to, and its straight line from {t0:.0f} tau "
                    f"changes it by {rel:+.3f} +- {err:.3f}, {beyond} tol at 2 sigma")
        elif self.regime == "no_flow":
            what = (f"extrapolates to arrest (steady KE {a.ke_inf.value:.3g} +- "
                    f"{a.ke_inf.err:.3g})")
        else:
            what = (f"levels off at {a.ke_inf.value:.3g} +- {a.ke_inf.err:.3g} (approach "
                    f"{a.state}, the window's gap {a.gap.value:+.3f} +- {a.gap.err:.3f})")
        side = "beyond" if abs(self.relative_change) > self.tol else "within"
        return f"{out}, {side} tol; over the whole flow the KE {what}"


#: :meth:`Regime.at_end` in words.
END_RULE = (
    "at max_time, the last average_time: no_flow if its KE per grain is below 1e-4; steady "
    "if its straight line changes the KE by at most tol, unless the approach fit over the "
    "whole flow (analysis.ApproachFit) sees no level and the straight line over the fit's "
    "longest span changes the KE by more than tol at 2 sigma (then no_flow if falling, "
    "unstable if rising); beyond tol, the approach fit decides: steady if the KE levels off "
    "above 1e-4 at 2 sigma, no_flow if it extrapolates to arrest, and with no level "
    "determined the same straight line: no_flow or unstable beyond tol at 2 sigma, else steady"
)


#: The shortest span [tau] the runaway rule compares: a flow mobilising from rest can speed up
#: at a steady rate for tens of tau before it levels off.
RUNAWAY_SPAN = 50.0
#: How ``run.until = "steady"`` calls a flow that is plainly running away before max_time.
RUNAWAY_RULE = (
    "unstable before max_time if, at least 4 spans of max(average_time, 50 tau) after the "
    "tilt, over each of the last three spans the KE grew by more than 2 tol (at 2 sigma) and "
    "the mean v_x "
    "grew at a rate not falling (each at least 0.9 of the one before): an approach to a "
    "steady state slows (SPEC §9: the gap halves every ~100 tau), a runaway does not"
)


def runaway(time: np.ndarray, ke: np.ndarray, vx: np.ndarray, average_time: float,
            tol: float = STEADY_TOL) -> bool:
    """Whether the flow is plainly running away (``RUNAWAY_RULE``)."""
    t = np.asarray(time, float)
    span = max(average_time, RUNAWAY_SPAN)
    if t.size < 12 or t[-1] - t[0] < 4 * span:
        return False
    rates = []
    for k in (3, 2, 1):
        sel = (t > t[-1] - k * span - 1e-9) & (t <= t[-1] - (k - 1) * span + 1e-9)
        if sel.sum() < 4:
            return False
        rel, err, _ = ke_trend(t[sel], np.asarray(ke)[sel])
        if rel - 2 * err <= 2 * tol:
            return False
        rates.append(float(np.polyfit(t[sel], np.asarray(vx)[sel], 1)[0]))
    return rates[0] > 0 and rates[1] >= 0.9 * rates[0] and rates[2] >= 0.9 * rates[1]


@dataclass
class UntilVerdict:
    """What ``run.until = "steady"`` makes of the flow so far: ``regime`` is None while it is
    not known; ``regime_obj`` is the rule's reading of the last ``average_time``."""

    regime: str | None
    reason: str
    regime_obj: Regime | None = None


#: With run.steady_rule = "approach": approach fits per average_time of flow, at most.
APPROACH_CHECKS = 10


def judge_until(time: np.ndarray, ke: np.ndarray, vx: np.ndarray, average_time: float,
                tol: float = STEADY_TOL, stop_runaway: bool = True,
                rule: str = "trend") -> UntilVerdict:  # fmt: skip
    """The regime of a flow still running, from its KE series since the tilt (``time`` [tau]
    from the tilt, ``ke`` per grain [m g d], ``vx`` the mean v_x [sqrt(g d)]):

    - ``no_flow`` once the KE per grain is below ``NO_FLOW_KE`` and still falling (over the
      last tenth of average_time, at least 1 tau in);
    - ``steady`` once the KE over the last full ``average_time`` is :attr:`Regime.settled`
      (``rule = "trend"``); with ``rule = "approach"`` it must also pass
      :func:`approach_verdict`, tried at the first row of each ``1 / APPROACH_CHECKS`` of
      average_time on the flow clock (a fixed grid: a resumed run tries where an unbroken one
      does);
    - ``unstable`` where :func:`runaway` says so (``stop_runaway``); at max_time the caller
      judges the last average_time with :meth:`Regime.at_end`.
    """
    if rule not in ("trend", "approach"):
        raise ValueError(f"judge_until: rule = {rule!r}; it must be 'trend' or 'approach'")
    t, e = np.asarray(time, float), np.asarray(ke, float)
    if t.size < 3:
        return UntilVerdict(None, "too few points")
    recent = t >= t[-1] - max(0.1 * average_time, 1.0) - 1e-9
    if t[-1] >= 1.0 and recent.sum() >= 3 and e[recent].mean() < NO_FLOW_KE:
        if np.polyfit(t[recent], e[recent], 1)[0] < 0:
            return UntilVerdict("no_flow", f"KE per grain {e[-1]:.3g} below {NO_FLOW_KE:g} "
                                "and falling")  # fmt: skip
    if t[-1] - t[0] >= average_time - 1e-9:
        sel = t >= t[-1] - average_time - 1e-9
        reg = Regime.compute(t[sel], e[sel], window_frac=1.0, tol=tol)
        if reg.settled:
            trend = UntilVerdict("steady", f"KE change {reg.relative_change:+.3f} +- "
                                 f"{reg.relative_change_err:.3f} over the last {average_time:g} "
                                 f"tau (|change| + 2 err <= {tol:g})", reg)  # fmt: skip
            if rule == "trend":
                return trend
            step = average_time / APPROACH_CHECKS
            if math.floor(t[-2] / step) < math.floor(t[-1] / step):
                return approach_verdict(t, e, trend, average_time, tol)
            return UntilVerdict(None, "KE flat; the approach is tried next at "
                                f"{step * math.ceil(t[-1] / step):g} tau", reg)  # fmt: skip
        if stop_runaway and runaway(t, e, vx, average_time, tol):
            return UntilVerdict("unstable", RUNAWAY_RULE, reg)
        return UntilVerdict(None, "not yet known", reg)
    return UntilVerdict(None, "shorter than average_time")


def judge_as_it_runs(time: np.ndarray, ke: np.ndarray, vx: np.ndarray, average_time: float,
                     tol: float = STEADY_TOL, rule: str = "trend"
                     ) -> tuple[UntilVerdict | None, float]:  # fmt: skip
    """The first verdict :func:`judge_until` reaches on a finished series, judged after each
    row as ``UntilRegime`` judges a running flow, and the flow time [tau] of that row (None and
    the last time if none). The judges do not touch the dynamics, so on the series of a run
    made with one rule this says where the other would have stopped the same trajectory."""
    t, e, v = (np.asarray(a, float) for a in (time, ke, vx))
    for k in range(3, t.size + 1):
        verdict = judge_until(t[:k], e[:k], v[:k], average_time, tol, rule=rule)
        if verdict.regime is not None:
            return verdict, float(t[k - 1])
    return None, float(t[-1]) if t.size else math.nan


#: Trailing spans of the flow, as fractions of its time since the tilt, that
#: :class:`ApproachFit` fits: the spread of their answers is its systematic error (a flow
#: mobilises from rest before its KE approaches the steady value exponentially).
APPROACH_SPANS = (0.3, 0.4, 0.5, 0.6, 0.7)
#: Length [tau] of the KE block means fitted (the KE is correlated over ~1-10 tau).
APPROACH_BLOCK = 5.0
#: Relaxation times tried, as multiples of a span's length.
_APPROACH_T = np.geomspace(1.0 / 30.0, 30.0, 241)
#: Blocks a span needs to be fitted.
_APPROACH_MIN_BLOCKS = 8


@dataclass
class ApproachFit(Analysis):
    """How far a flow's kinetic energy is from its steady value, by extrapolation (SPEC §9: the
    remaining approach decays about exponentially, halving every ~100 tau at H ~ 36 d).

    On each trailing span of ``spans`` the block means (``block`` tau) of the KE per grain are
    fitted with KE(t) = ke_inf - D exp(-(t - t_end) / T): T on a grid, ke_inf and D by least
    squares. A span of a rising series starts no earlier than the KE first reached half its
    final mean. ``gap`` = 1 - <KE>_window / ke_inf is how far the averaging window's mean KE lies
    below the steady value (negative: above it, a flow slowing down to its state). A span whose
    best T is the grid's top (30 spans) shows no curvature: it counts as flat, at its mean, if
    its straight line changes the KE by at most ``tol``, and otherwise as having seen no
    levelling-off. Each result is the median over the spans that saw one; its error adds their
    spread (half the range) and their median statistical error (from the fit's covariance, the
    residuals giving the noise, scaled by their lag-1 autocorrelation; for T the Delta chi^2 = 1
    range) in quadrature. ``state``:

    - ``levelled``: ``gap_range`` within +-``tol``;
    - ``approaching``: a levelling-off seen on most spans, the gap not known within ``tol``;
    - ``no_approach``: none seen on most spans (ke_inf is not determined: the KE grows about
      linearly or faster);
    - ``no_flow`` (the window's KE, or the extrapolated one, below ``NO_FLOW_KE``) or
      ``too_short`` (no span of 8 blocks): no gap.
    """

    tol: float = STEADY_TOL
    block: float = APPROACH_BLOCK
    spans: tuple[float, ...] = APPROACH_SPANS
    ke_inf = result("the extrapolated steady KE per grain [m g d] (Fitted)")
    relaxation_time = result("T [tau] (Fitted)")
    gap = result("1 - window mean KE / ke_inf [1] (Fitted)")
    gap_range = result("(lo, hi) of the gap: the spans' estimates widened by their median "
                       "statistical error [1]")
    state = result("levelled, approaching, no_approach, no_flow or too_short")
    window = result("(t0, t1) of the window whose mean KE the gap compares [tau]")
    per_span = result("one dict per span fitted: span, t_from, ke_inf, T, gap, their errors")
    wander = result("the standard deviation of window-length means of the KE about the fitted "
                    "approach, over the longest span that saw one, relative to ke_inf [1]: "
                    "how far the KE of a window like this one wanders on scales that its own "
                    "errors cannot see (NaN with fewer than 4 such stretches)")
    wander_stretches = result("how many window-length stretches ``wander`` is the scatter of")

    def compute(self, time: np.ndarray, ke_per_grain: np.ndarray,
                window: tuple[float, float] | None = None) -> ApproachFit:  # fmt: skip
        """``time`` [tau] and ``ke_per_grain`` [m g d] of the flow since the tilt; ``window``
        the averaging window (default: the last tenth of the series)."""
        if not self.block > 0:
            raise ValueError(f"ApproachFit: block = {self.block} tau; it must be > 0")
        t, e = np.asarray(time, float), np.asarray(ke_per_grain, float)
        if window is None:
            window = (float(t[-1] - 0.1 * (t[-1] - t[0])), float(t[-1]))
        self.window = (float(window[0]), float(window[1]))
        inw = (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)
        self.ke_inf = self.relaxation_time = self.gap = NAN
        self.gap_range = (math.nan, math.nan)
        self.per_span = []
        self.wander, self.wander_stretches = math.nan, 0
        if inw.sum() == 0 or t.size < 3:
            self.state = "too_short"
            return self
        ke_w, ke_w_err = mean_with_error(t[inw], e[inw], self.block)
        if ke_w < NO_FLOW_KE:
            self.state = "no_flow"
            return self
        if not math.isfinite(ke_w_err):
            ke_w_err = 0.0
        tb, eb = block_means(t, e, self.block)
        rising = eb[-1] > eb[0]
        half = tb[np.argmax(eb >= 0.5 * ke_w)] if rising else -math.inf
        for frac in self.spans:
            t_from = max(float(t[-1] - frac * (t[-1] - t[0])), float(half))
            sel = tb >= t_from
            if sel.sum() >= _APPROACH_MIN_BLOCKS:
                fit = _approach_span(tb[sel], eb[sel], ke_w, ke_w_err, self.tol)
                self.per_span.append({"span": frac, "t_from": t_from, **fit})
        if not self.per_span:
            self.state = "too_short"
            return self
        seen = [s for s in self.per_span if s["seen"]]
        if 2 * len(seen) < len(self.per_span):
            self.state = "no_approach"
            return self

        def summed(key: str, err: Any) -> tuple[Fitted, float]:
            v = np.array([s[key] for s in seen])
            if not np.isfinite(v).any():
                return NAN, math.nan
            stat = float(np.nanmedian([err(s) for s in seen]))
            syst = 0.5 * float(np.nanmax(v) - np.nanmin(v))
            return Fitted(float(np.nanmedian(v)), math.hypot(stat, syst)), stat

        self.ke_inf, _ = summed("ke_inf", lambda s: s["ke_inf_err"])
        self.relaxation_time, _ = summed("T", lambda s: 0.5 * (s["T_hi"] - s["T_lo"]))
        self.gap, stat = summed("gap", lambda s: s["gap_err"])
        g = [s["gap"] for s in seen if math.isfinite(s["gap"])]
        self.gap_range = (min(g) - stat, max(g) + stat) if g else (math.nan, math.nan)
        if not self.ke_inf.value >= NO_FLOW_KE:  # extrapolates to arrest
            self.state = "no_flow"
            self.gap = NAN
        elif -self.tol <= self.gap_range[0] and self.gap_range[1] <= self.tol:
            self.state = "levelled"
        else:
            self.state = "approaching"
        if self.state != "no_flow":
            self._measure_wander(tb, eb, seen)
        return self

    def _measure_wander(self, tb: np.ndarray, eb: np.ndarray, seen: list[dict[str, Any]]
                        ) -> None:  # fmt: skip
        # The longest span has the most window-length stretches. Its fit's three parameters
        # vary on the scale of the span and take out some of the wander too: the scatter of
        # the stretches' means has n - 3 degrees of freedom (calibrated on AR(1) series,
        # tests).
        s = _longest(seen)
        sel = tb >= s["t_from"] - 1e-9
        r = eb[sel] - _span_curve(s, tb[sel])
        m = max(int(round((self.window[1] - self.window[0]) / self.block)), 1)
        n = r.size // m
        self.wander_stretches = int(n)
        if n >= 4 and s["ke_inf"] > 0:
            means = r[r.size - n * m:].reshape(n, m).mean(axis=1)
            self.wander = float(np.std(means, ddof=3)) / s["ke_inf"]

    def curve(self, t: np.ndarray) -> np.ndarray:
        """The fitted KE(t) [m g d] of the span whose gap is the median (of an even count of
        spans, the larger of the middle two, where the results average them), over that span
        (NaN before it, or where nothing was fitted)."""
        t = np.asarray(t, float)
        if self.state not in ("levelled", "approaching"):
            return np.full_like(t, math.nan)
        seen = sorted((s for s in self.per_span if s["seen"]), key=lambda s: s["gap"])
        return _span_curve(seen[len(seen) // 2], t)

    def longest_curve(self, t: np.ndarray) -> np.ndarray:
        """The fitted KE(t) [m g d] of the longest span that saw a levelling-off, over that
        span (NaN before it, or where nothing was fitted): what ``wander`` is measured about."""
        t = np.asarray(t, float)
        seen = [s for s in self.per_span if s["seen"]]
        if self.state not in ("levelled", "approaching") or not seen:
            return np.full_like(t, math.nan)
        return _span_curve(_longest(seen), t)

    def to_dict(self) -> dict[str, Any]:
        return {"state": self.state, **self.gap.items("gap"), "gap_range": list(self.gap_range),
                **self.ke_inf.items("ke_inf"), **self.relaxation_time.items("relaxation_time"),
                "window": list(self.window), "spans": [s["span"] for s in self.per_span],
                "gap_by_span": [s["gap"] for s in self.per_span], "wander": self.wander,
                "wander_stretches": self.wander_stretches}  # fmt: skip


def _longest(spans: list[dict[str, Any]]) -> dict[str, Any]:
    # The longest span fitted: the most window-length stretches for the wander.
    return max(spans, key=lambda s: s["length"])


def _span_curve(s: dict[str, Any], t: np.ndarray) -> np.ndarray:
    # One span's fitted KE(t): flat at its mean where it saw no curvature; NaN before it.
    fit = (np.full_like(t, s["ke_inf"]) if not math.isfinite(s["T"])
           else s["ke_inf"] - s["D"] * np.exp(-(t - s["t_end"]) / s["T"]))  # fmt: skip
    return np.where(t >= s["t_from"] - 1e-9, fit, math.nan)


def _means_by_block(k: np.ndarray, t: np.ndarray, e: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The means of ``t`` and ``e`` over each block index of ``k`` that has points."""
    n = np.bincount(k)
    ok = n > 0
    return np.bincount(k, t)[ok] / n[ok], np.bincount(k, e)[ok] / n[ok]


def block_means(t: np.ndarray, e: np.ndarray, block: float) -> tuple[np.ndarray, np.ndarray]:
    """Means of ``t`` and ``e`` over consecutive blocks of ``block`` tau from t[0]."""
    return _means_by_block(((t - t[0]) / block + 1e-9).astype(int), t, e)


def mean_with_error(t: np.ndarray, e: np.ndarray, block: float) -> tuple[float, float]:
    """The mean of a series ``e`` sampled at ``t`` [tau] and its standard error from its means
    over ``block`` tau blocks, their variance scaled by the AR(1) factor (NaN with fewer than 3
    blocks)."""
    _, b = block_means(t, e, block)
    err = (float(np.std(b, ddof=1)) * math.sqrt(_ar1_factor(b) / b.size) if b.size >= 3
           else math.nan)  # fmt: skip
    return float(np.mean(e)), err


def _approach_span(tb: np.ndarray, eb: np.ndarray, ke_w: float, ke_w_err: float,
                   tol: float) -> dict[str, Any]:  # fmt: skip
    """KE = ke_inf - D exp(-(t - t_end)/T) on one span's block means, T on a grid: the best
    fit, ke_inf's error from the fit's covariance (sigma^2 from its residuals, scaled for their
    correlation), the range of the
    T whose chi^2 is within 1 of the best's, and the gap with its error (KE_inf's and that of
    the window's mean, ``ke_w_err``, together). Where the best T is the
    grid's top the span shows no curvature: if its straight line changes the KE by at most
    ``tol`` it is flat, at its mean (the line's error as the error); else it saw no
    levelling-off (``seen`` False)."""
    length = float(tb[-1] - tb[0])
    rows = []
    for T in _APPROACH_T * length:
        X = np.column_stack([np.ones_like(tb), -np.exp(-(tb - tb[-1]) / T)])
        coef, *_ = np.linalg.lstsq(X, eb, rcond=None)
        res = eb - X @ coef
        rows.append((float(res @ res), T, coef))
    sse = np.array([r[0] for r in rows])
    best = int(sse.argmin())
    _, T, (k, D) = rows[best]
    k, D = float(k), float(D)
    x = np.exp(-(tb - tb[-1]) / T)
    # The KE wanders on scales longer than a block (residuals correlated by 0.5-0.8 from one
    # 5 tau block to the next in the laptop runs): the noise variance is scaled by the AR(1)
    # factor (1 + rho) / (1 - rho) of the residuals.
    s2 = sse[best] / max(tb.size - 3, 1) * _ar1_factor(eb - k + D * x)
    T_ok = [r[1] for r in rows if r[0] <= sse[best] + s2]
    # ke_inf's error from the full covariance (T included: extrapolation couples them).
    J = np.column_stack([np.ones_like(tb), -x, -D * x * (tb - tb[-1]) / T**2])
    dk = math.sqrt(max(np.linalg.pinv(J.T @ J)[0, 0] * s2, 0.0))
    T_lo, T_hi = min(T_ok), max(T_ok)
    seen = True
    if T >= 0.999 * _APPROACH_T[-1] * length:
        X = np.column_stack([np.ones_like(tb), tb])
        (a, slope), (_, err), _ = linear_fit(X, eb)
        k = float(eb.mean())
        seen = abs(slope * length) <= tol * k
        T = T_lo = T_hi = math.nan
        D, dk = 0.0, err * length * math.sqrt(_ar1_factor(eb - a - slope * tb))
    ok = k > 0
    return {"length": length, "t_end": float(tb[-1]), "T": float(T), "T_lo": float(T_lo),
            "T_hi": float(T_hi), "ke_inf": k, "ke_inf_err": dk, "D": D,
            "gap": 1.0 - ke_w / k if ok else math.nan,
            "gap_err": math.hypot(ke_w * dk / k**2, ke_w_err / k) if ok else math.nan,
            "seen": bool(seen)}


def _ar1_factor(res: np.ndarray) -> float:
    """(1 + rho) / (1 - rho) for the lag-1 autocorrelation rho of residuals (rho in [0, 0.9]):
    how much a correlated series' noise variance exceeds what its scatter shows."""
    r = np.asarray(res, float) - float(np.mean(res))
    den = float(r @ r)
    rho = min(max(float(r[:-1] @ r[1:]) / den, 0.0), 0.9) if den > 0 and r.size > 2 else 0.0
    return (1.0 + rho) / (1.0 - rho)


def approach_verdict(time: np.ndarray, ke: np.ndarray, trend: UntilVerdict,
                     average_time: float, tol: float = STEADY_TOL) -> UntilVerdict:  # fmt: skip
    """``run.steady_rule = "approach"``: a flow whose KE the trend rule found flat
    (``trend``) is steady only once :class:`ApproachFit` finds the last ``average_time``
    levelled, its KE within ``tol`` of the extrapolated steady KE over the whole error range:
    a slow creep that a 50 tau trend cannot see does not pass."""
    t = np.asarray(time, float)
    fit = ApproachFit(tol=tol).compute(t, ke, (float(t[-1] - average_time), float(t[-1])))
    lo, hi = fit.gap_range
    gap = (f"gap to the extrapolated steady KE {fit.gap.value:+.3f} +- {fit.gap.err:.3f} "
           f"({lo:+.3f} to {hi:+.3f})" if math.isfinite(fit.gap.value) else "no gap fitted")
    if fit.state == "levelled":
        return UntilVerdict("steady", f"{trend.reason}; approach levelled: {gap}",
                            trend.regime_obj)  # fmt: skip
    return UntilVerdict(None, f"KE flat over the last {average_time:g} tau, but the approach "
                        f"is {fit.state}: {gap}", trend.regime_obj)  # fmt: skip


# --- profiles --------------------------------------------------------------------------------


@dataclass
class Profile:
    """A time-averaged profile: z [d] from the top of the base, phi, v_x and optionally stress.

    ``vx_err`` is the standard error of v_x per bin (from the spread between windows) and is used
    to weight the fits; ``tau`` is the shear traction on z-planes, -sigma_zx of eq. 8 (positive
    down the slope), ``szz`` the normal stress (both optional).
    """

    z: np.ndarray
    phi: np.ndarray
    vx: np.ndarray
    vx_err: np.ndarray | None = None
    tau: np.ndarray | None = None
    szz: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def rho(self) -> np.ndarray:
        return self.phi * RHO_S

    def shear_rate(self) -> np.ndarray:
        """dv_x/dz by central differences [1/tau]."""
        return np.gradient(self.vx, self.z)


#: The contact part of the stress (eq. 8) that ``average_windows`` keeps in ``extra``.
CONTACT_STRESS = ("sxx_c", "szz_c", "sxz_c", "szx_c")
#: And its parts from the normal forces alone, of all pairs (_n) and of the gap's (_g).
STRESS_PARTS = ("sxx_n", "szz_n", "sxz_n", "sxx_g", "szz_g", "sxz_g")


def average_windows(prof: dict[str, np.ndarray], t_from: float, base_top: float,
                    t_to: float = math.inf) -> Profile:  # fmt: skip
    """Mean of the windows of ``profiles.csv`` that end after ``t_from`` (and by ``t_to``); z from
    the base top. ``extra["phi_windows"]`` keeps each window's phi (for errors that know time)."""
    sel = (prof["t_end"] > t_from + 1e-9) & (prof["t_end"] <= t_to + 1e-9)
    wins = np.unique(prof["window"][sel])
    if wins.size == 0 and math.isfinite(t_to):
        raise ValueError(f"average_windows: no window ends in ({t_from:g}, {t_to:g}] tau (they "
                         f"end from {prof['t_end'].min():g} to {prof['t_end'].max():g} tau)")
    if wins.size == 0:
        wins = np.unique(prof["window"])[-1:]
    stack = {}
    contact = [k for k in CONTACT_STRESS if k in prof]  # profiles.csv has them since 2026-12
    for key in ("phi", "vx", "vz", "szz", "szx", "sxz", "T", "coordination", "rho", *contact):
        stack[key] = np.array([prof[key][prof["window"] == w] for w in wins])
    z = prof["z"][prof["window"] == wins[0]] - base_top
    n = len(wins)
    mean = {k: a.mean(axis=0) for k, a in stack.items()}
    # The stress's parts, over the windows that have them (a run resumed from a checkpoint
    # written before them has one window without).
    parts = [k for k in STRESS_PARTS if k in prof]
    for key in parts:
        a = np.array([prof[key][prof["window"] == w] for w in wins])
        with np.errstate(invalid="ignore"):
            known = np.isfinite(a).all(axis=1)
            mean[key] = a[known].mean(axis=0) if known.any() else np.full(a.shape[1], np.nan)
    # Rate of change of the momentum density per bin (the inertia in the momentum balance of a
    # flow that is not steady): from the instantaneous momentum of the first and last samples
    # of the span where the sampler kept it (exact up to sampling noise), else the trend of the
    # window means (profiles from elsewhere).
    first, last = prof["window"] == wins[0], prof["window"] == wins[-1]
    t0, t1 = float(prof["t_start"][first][0]), float(prof["t_end"][last][0])
    if "mx_t0" in prof and np.all(np.isfinite(prof["mx_t0"][first])) and t1 > t0:
        dmom = (prof["mx_t1"][last] - prof["mx_t0"][first]) / (t1 - t0)
        dmomz = (prof["mz_t1"][last] - prof["mz_t0"][first]) / (t1 - t0)
    else:
        t_mid = np.array([0.5 * (prof["t_start"][prof["window"] == w][0]
                                 + prof["t_end"][prof["window"] == w][0])
                          for w in wins])  # fmt: skip

        def trend(a: np.ndarray) -> np.ndarray:
            return np.polyfit(t_mid, a, 1)[0] if n >= 2 else np.zeros(z.size)

        dmom = trend(stack["rho"] * stack["vx"])
        dmomz = trend(stack["rho"] * stack["vz"])
    vx_err = stack["vx"].std(axis=0, ddof=1) / math.sqrt(n) if n > 1 else None
    keep = z > 0
    has_stress = bool(np.isfinite(mean["szz"][keep]).any())
    return Profile(
        z=z[keep], phi=mean["phi"][keep], vx=mean["vx"][keep],
        vx_err=None if vx_err is None else vx_err[keep],
        tau=-mean["szx"][keep] if has_stress else None,
        szz=mean["szz"][keep] if has_stress else None,
        extra={"T": mean["T"][keep], "coordination": mean["coordination"][keep],
               "vz": mean["vz"][keep],
               "dmom_dt": dmom[keep], "dmomz_dt": dmomz[keep], "n_windows": np.array(n),
               "phi_windows": stack["phi"][:, keep], "t_span": np.array([t0, t1]),
               **{k: mean[k][keep] for k in (*contact, *parts)}},
    )  # fmt: skip


def free_surface(p: Profile) -> tuple[float, float]:
    """Height where phi falls to half its bulk value (linear interpolation), and bulk phi."""
    top = int(np.flatnonzero(p.phi > 0.05).max())
    lo = max(1, int(0.1 * top))
    phi_bulk = float(np.median(p.phi[lo : max(lo + 1, int(0.7 * top))]))
    half = 0.5 * phi_bulk
    for k in range(min(top + 1, p.phi.size - 1), 0, -1):
        if p.phi[k - 1] >= half > p.phi[k]:
            frac = (p.phi[k - 1] - half) / (p.phi[k - 1] - p.phi[k])
            return float(p.z[k - 1] + frac * (p.z[k] - p.z[k - 1])), phi_bulk
    return float(p.z[top]), phi_bulk


# --- plug ------------------------------------------------------------------------------------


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
    """

    rate_frac: float = 0.1
    plug_thickness = result("w [d]")
    plug_thickness_err = result("its uncertainty [d]")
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
            self.plug_thickness_err = math.hypot(s["width"], s["z_p_err"])
            self.method = "volume_fraction_step"
        else:
            self.plug_thickness = self.velocity_plug
            lo, hi = self.velocity_plug_range
            # How sharp the plug's edge is: a rigid plug's shear rate falls to zero within a
            # bin, a creeping one's over several d.
            self.plug_thickness_err = max(0.5 * (hi - lo), 0.5 * float(np.median(np.diff(p.z))))
            self.method = "shear_rate"
        return self

    def to_dict(self) -> dict[str, Any]:
        return {"surface_height": self.surface_height, "plug_thickness": self.plug_thickness,
                "plug_thickness_err": self.plug_thickness_err, "plug_method": self.method,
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


def jackknife_se(x: np.ndarray) -> float:
    """The delete-one jackknife's standard error from the n values without one block each:
    sqrt((n - 1) / n * sum (x_i - mean x)^2)."""
    n = x.size
    return float(np.sqrt((n - 1) / n * ((x - x.mean()) ** 2).sum()))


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
        ref = float(np.mean(approach.longest_curve(np.linspace(w0, w1, 21))))
        first = float(prof["t_start"].min())
        while len(self.stretches) < self.max_stretches:
            b = self.stretches[-1][0]
            a = b - length
            if a < first - 1e-9:
                break
            c = float(np.mean(approach.longest_curve(np.linspace(a, b, 21))))
            if not (math.isfinite(c) and abs(c / ref - 1.0) <= self.tol):
                break
            self.stretches.append((a, b))
        rows = [dict(window_values)]
        for a, b in self.stretches[1:]:
            try:
                rows.append(measure(average_windows(prof, a, base_top, t_to=b)))
            except (ValueError, RuntimeError, AssertionError):  # a fit that failed
                rows.append({})
        for key in window_values:
            x = np.array([math.nan if r.get(key) is None else r[key] for r in rows], float)
            self.values[key] = x.tolist()
            ok = x[np.isfinite(x)]
            self.sd[key] = (float(np.std(ok, ddof=1)) if ok.size >= self.min_stretches
                            else math.nan)  # fmt: skip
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
    the blocks that end in (``t_from``, ``t_to``] (the regime's window), with its standard
    error: a plug whose thickness has settled has a rate within error of zero.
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
            self.growth_rate_err = float(e[0])
            self.fit_window = (float(fit[0]["t_start"]), float(fit[-1]["t_end"]))
        return self

    def to_dict(self) -> dict[str, Any]:
        return {"block": self.block, "growth_rate": self.growth_rate,
                "growth_rate_err": self.growth_rate_err, "fit_window": list(self.fit_window),
                "blocks": len(self.rows)}  # fmt: skip


# --- Bagnold fits ----------------------------------------------------------------------------


def bagnold_velocity(z, kappa, c, h, v_slip=0.0):
    """Eq. 12: v = v_slip + (2/3) sqrt(c/kappa) [h^1.5 - (h - z)^1.5], for 0 <= z <= h."""
    zz = np.minimum(z, h)
    return v_slip + (2.0 / 3.0) * np.sqrt(c / kappa) * (h**1.5 - (h - zz) ** 1.5)


def modified_bagnold_velocity(z, kappa, beta, c, h, v_slip=0.0):
    """Solution of kappa gdot^2 + beta gdot = c (h - z) with v(0) = v_slip (SPEC §7, eq. A5
    corrected): v = 2/(3 c sqrt(kappa)) [(kappa G^2 + c h)^1.5 - (kappa G^2 + c (h-z))^1.5] - G z,
    G = beta / (2 kappa); above h (the plug) v stays at v(h)."""
    zz = np.minimum(z, h)
    G = beta / (2.0 * kappa)
    kg = kappa * G * G
    return v_slip + (2.0 / (3.0 * c * np.sqrt(kappa))) * (
        (kg + c * h) ** 1.5 - (kg + c * (h - zz)) ** 1.5
    ) - G * zz


def modified_bagnold_rate(z, kappa, beta, c, h):
    """gdot(z) = -G + sqrt(G^2 + c (h - z) / kappa) [1/tau]."""
    G = beta / (2.0 * kappa)
    return -G + np.sqrt(G * G + c * np.maximum(h - z, 0.0) / kappa)


def _layer_density(p: Profile, surface_height: float) -> float:
    """Bulk density of the flowing layer [m/d^3]: 1 d above the base to 1.5 d below the top."""
    H = surface_height
    return float(np.mean(p.rho[(p.z > 1.0) & (p.z < H - 1.5)])) if H > 3 else RHO_S * 0.58


def _weights(p: Profile, layer: np.ndarray) -> np.ndarray | None:
    if p.vx_err is not None and np.all(p.vx_err[layer] > 0):
        return np.maximum(p.vx_err, 1e-3 * np.abs(p.vx).max())
    return None


@dataclass
class BagnoldFit(Analysis):
    """Eq. 12 fitted to the whole bed's v_x(z), 0 < z < h (h the free surface): Bagnold's
    sigma = kappa gdot^2 with c = rho g sin(theta) from the layer's bulk density and a free
    slip velocity at the base."""

    kappa = result("Fitted kappa [m/d]")
    v_slip = result("Fitted slip velocity [sqrt(g d)]")
    rms_residual = result("rms of v - fit [sqrt(g d)]")
    h = result("fitted height [d] (the free surface)")
    c = result("rho g sin(theta) [m g/d^3]")

    def compute(self, p: Profile, theta_deg: float, surface_height: float,
                weights_below: float | None = None) -> BagnoldFit:  # fmt: skip
        """``weights_below`` [d]: the v_x errors weight the fit if every bin below this height
        has one (default: the surface; the modified fit's flowing thickness in ``summarize``,
        so that both fits weigh alike)."""
        H = surface_height
        self.c = c = _layer_density(p, H) * math.sin(math.radians(theta_deg))
        self.h = H
        whole = (p.z > 0) & (p.z < H)
        z, v = p.z[whole], p.vx[whole]
        top = H if weights_below is None else weights_below
        sig = _weights(p, (p.z > 0) & (p.z < top))
        s = None if sig is None else sig[whole]
        popt, pcov = curve_fit(lambda zz, k, vs: bagnold_velocity(zz, k, c, H, vs), z, v,
                               p0=(1.0, max(v[0], 0.0)), sigma=s, bounds=([1e-8, -10], [1e8, 100]),
                               maxfev=MAXFEV)  # fmt: skip
        err = np.sqrt(np.diag(pcov))
        res = v - bagnold_velocity(z, popt[0], c, H, popt[1])
        self.kappa = Fitted(float(popt[0]), float(err[0]))
        self.v_slip = Fitted(float(popt[1]), float(err[1]))
        self.rms_residual = float(np.sqrt(np.mean(res**2)))
        return self

    def velocity(self, z: np.ndarray) -> np.ndarray:
        """The fitted v_x(z) [sqrt(g d)]."""
        return bagnold_velocity(z, self.kappa.value, self.c, self.h, self.v_slip.value)

    def to_dict(self) -> dict[str, Any]:
        return {**self.kappa.items("kappa"), **self.v_slip.items("v_slip"),
                "rms_residual": self.rms_residual, "h": self.h}

    def plot(self, ax: Any = None) -> Any:
        ax = self._axis(ax)
        z = np.linspace(0, self.h, 200)
        ax.plot(z, self.velocity(z), "b-", label=f"Bagnold, kappa = {self.kappa.value:.3g}")
        return ax


def _best_fit(model: Any, z: np.ndarray, v: np.ndarray, sigma: np.ndarray | None,
              starts: list[tuple[float, ...]], bounds: tuple[list[float], list[float]]
              ) -> tuple[np.ndarray, np.ndarray, float]:  # fmt: skip
    """curve_fit from each start (clipped into ``bounds``); the fit of least rms residual:
    (parameters, covariance, rms)."""
    best = None
    for p0 in starts:
        p0 = tuple(np.clip(p0, bounds[0], bounds[1]))
        try:
            po, pc = curve_fit(model, z, v, p0=p0, sigma=sigma, bounds=bounds, maxfev=MAXFEV)
        except (RuntimeError, np.linalg.LinAlgError):  # e.g. a bed at rest: no shape to fit
            continue
        r = float(np.sqrt(np.mean((v - model(z, *po)) ** 2)))
        if best is None or r < best[2]:
            best = (po, pc, r)
    assert best is not None, "modified Bagnold fit failed from every start"
    return best


def flowing_thickness(surface_height: float, plug_thickness: float) -> float:
    """h [d]: the bed below the plug (the whole bed where the plug is unknown), at least 1 d."""
    w = plug_thickness if np.isfinite(plug_thickness) else 0.0
    return max(surface_height - w, 1.0)


@dataclass
class ModifiedBagnoldFit(Analysis):
    """The modified Bagnold law kappa gdot^2 + beta gdot = c (h - z) (SPEC §7, eq. A5
    corrected) fitted to v_x(z), with a free slip velocity; the best of several starts.

    h is where the law's stress reaches the yield stress sigma_c = c w (eq. 13) and gdot
    reaches zero. With ``free_h`` False it is h = surface - plug thickness and the fit takes
    the flowing layer 0 < z < h (SPEC §7, for a plug whose interface is measured). With
    ``free_h`` True h is a fourth parameter, the law's own yield point, fitted to the whole bed
    up to 1 d below the surface with the plug riding at v(h): a plug found from a shear-rate
    threshold sits where gdot is still a tenth of its maximum, and gdot of the law falls
    linearly to zero over the last few d below h, so fixing h there biases kappa and beta
    (tested: Omega 2-4 times low on the exact law). Where the fitted h reaches the surface
    (no yield point in the bed, as without cohesion) h is held there, 0.5 d below it, and the
    other three fitted again. ``linear_layer`` = 2 beta^2 / (kappa c)
    [d]: the depth below the plug over which the linear term dominates the stress."""

    free_h: bool = False
    kappa = result("Fitted kappa [m/d]")
    beta = result("Fitted beta [m/(d tau)]")
    v_slip = result("Fitted slip velocity [sqrt(g d)]")
    rms_residual = result("rms of v - fit [sqrt(g d)]")
    h = result("flowing thickness [d]")
    h_err = result("its standard error [d] (0 where h is given)")
    h_from = result("'plug' (h given), 'fit' (h fitted) or 'surface' (the fit's yield point "
                    "reached the surface: no plug, h its top)")
    c = result("rho g sin(theta) [m g/d^3]")
    linear_layer = result("Fitted depth where beta gdot = kappa gdot^2 [d]")
    covariance = result("covariance of (kappa, beta), and h where it is fitted")

    def compute(self, p: Profile, theta_deg: float, plug_thickness: float,
                surface_height: float,
                start: BagnoldFit | None = None) -> ModifiedBagnoldFit:  # fmt: skip
        """``plug_thickness``: w [d], the plug (with ``free_h``: where the search for h
        starts); ``start``: the Bagnold fit the search starts from (made here if None)."""
        H = surface_height
        h0 = flowing_thickness(H, plug_thickness)
        self.c = c = _layer_density(p, H) * math.sin(math.radians(theta_deg))
        layer = (p.z > 0) & (p.z < (max(H - 1.0, 1.0) if self.free_h else h0))
        sig = _weights(p, layer)
        z, v = p.z[layer], p.vx[layer]
        s = None if sig is None else sig[layer]
        start = start or BagnoldFit().compute(p, theta_deg, H, weights_below=h0)
        k0, vs0 = start.kappa.value, start.v_slip.value
        b0s = (0.0, 1.0, 10.0, 50.0)
        lo, hi = [1e-8, 0.0, -10], [1e8, 1e6, 100]

        def fixed(hh):
            def model(zz, k, b, vs):
                return modified_bagnold_velocity(zz, k, b, c, hh, vs)

            return _best_fit(model, z, v, s, [(k0, b0, vs0) for b0 in b0s], (lo, hi))

        self.h_from, self.h, self.h_err = "plug", h0, 0.0
        if self.free_h:
            def model(zz, k, b, hh, vs):
                return modified_bagnold_velocity(zz, k, b, c, hh, vs)

            hi_h = max(H - 0.5, 1.5)
            starts = [(k0, b0, hh, vs0) for hh in dict.fromkeys((h0, 0.5 * (h0 + hi_h), hi_h - 0.5))
                      for b0 in b0s]  # fmt: skip
            po, pc, r = _best_fit(model, z, v, s, starts,
                                  (lo[:2] + [1.0] + lo[2:], hi[:2] + [hi_h] + hi[2:]))
            if po[2] > hi_h - 1e-3:  # no yield point below the surface: no plug, h is its top
                (po, pc, r), self.h_from, self.h = fixed(hi_h), "surface", hi_h
                self.covariance = pc[:2, :2]
            else:
                self.h_from, self.h, self.h_err = "fit", float(po[2]), float(np.sqrt(pc[2, 2]))
                self.covariance = pc[:3, :3]
        else:
            po, pc, r = fixed(h0)
            self.covariance = pc[:2, :2]
        e = np.sqrt(np.abs(np.diag(pc)))
        self.kappa = Fitted(float(po[0]), float(e[0]))
        self.beta = Fitted(float(po[1]), float(e[1]))
        self.v_slip = Fitted(float(po[-1]), float(e[-1]))
        self.rms_residual = r
        # Depth below the plug where the linear term's stress equals Bagnold's (beta gdot =
        # kappa gdot^2, so c s = 2 beta^2 / kappa): above it the shear rate, and with it I and
        # phi, fall off linearly to the plug. A phi step is no sharper than this, so a plug shows
        # one only where it is well under the flowing thickness h.
        self.linear_layer = NAN
        if po[0] > 0 and po[1] > 0:
            ll = 2.0 * po[1] ** 2 / (po[0] * c)
            self.linear_layer = Fitted(float(ll), float(ll * math.hypot(2.0 * e[1] / po[1],
                                                                         e[0] / po[0])))
        return self

    def velocity(self, z: np.ndarray) -> np.ndarray:
        """The fitted v_x(z) [sqrt(g d)]."""
        return modified_bagnold_velocity(z, self.kappa.value, self.beta.value, self.c, self.h,
                                         self.v_slip.value)  # fmt: skip

    def shear_rate(self, z: np.ndarray | float, kappa: Any = None, beta: Any = None,
                   h: Any = None) -> Any:  # fmt: skip
        """The fitted gdot(z) [1/tau] (or that of other kappa, beta, h)."""
        k = self.kappa.value if kappa is None else kappa
        b = self.beta.value if beta is None else beta
        return modified_bagnold_rate(z, k, b, self.c, self.h if h is None else h)

    def to_dict(self) -> dict[str, Any]:
        out = {**self.kappa.items("kappa"), **self.beta.items("beta"),
               **self.v_slip.items("v_slip"), "rms_residual": self.rms_residual, "h": self.h,
               "h_err": self.h_err, "h_from": self.h_from}
        if math.isfinite(self.linear_layer.value):
            out.update(self.linear_layer.items("linear_layer"))
        return out

    def plot(self, ax: Any = None) -> Any:
        ax = self._axis(ax)
        z = np.linspace(0, self.h, 200)
        ax.plot(z, self.velocity(z), "r-",
                label=f"modified, kappa = {self.kappa.value:.3g}, beta = {self.beta.value:.3g}")
        return ax


#: Heights (fractions of the flowing thickness h) where Omega is reported.
OMEGA_HEIGHTS = (("h/4", 0.25), ("h/2", 0.5), ("3h/4", 0.75))
OMEGA_BOUND_CAP = 1e9  # a lower bound of Omega where kappa <= 0 in most draws (JSON has no inf)


@dataclass
class OmegaRatio(Analysis):
    """Omega = beta / (kappa gdot) (eq. 14), the linear term's share against Bagnold's, at
    h/4, h/2, 3h/4 with the fit's own gdot; its error from the covariance of (kappa, beta),
    and h where the fit found it (``draws`` Monte-Carlo draws; half the 16-84 % range, robust
    to draws with kappa near 0)."""

    draws: int = 2000
    seed: int = 0
    omega = result("{'h/4': Fitted, 'h/2': ..., '3h/4': ...} (dimensionless)")

    def _draws(self, fit: ModifiedBagnoldFit, cov: np.ndarray) -> np.ndarray:
        """(``draws``, 3) draws of (kappa, beta, h) about the fit's values with covariance
        ``cov``; where h was given, every draw at the fit's h."""
        mean = (fit.kappa.value, fit.beta.value, fit.h)[: cov.shape[0]]
        draws = np.random.default_rng(self.seed).multivariate_normal(
            mean, cov, size=self.draws, check_valid="ignore")
        if draws.shape[1] == 2:
            draws = np.column_stack([draws, np.full(len(draws), fit.h)])
        return draws

    def compute(self, fit: ModifiedBagnoldFit) -> OmegaRatio:
        k, b = fit.kappa.value, fit.beta.value
        draws = np.empty((0, 3))
        if np.all(np.isfinite(fit.covariance)):  # not where the fit could not estimate it
            draws = self._draws(fit, fit.covariance)
        draws = draws[(draws[:, 0] > 0) & (draws[:, 1] >= 0) & (draws[:, 2] > 0)]
        self.omega = {}
        for name, frac in OMEGA_HEIGHTS:
            value = float(b / (k * fit.shear_rate(frac * fit.h)))
            err = math.nan
            if draws.shape[0] > 10:
                gd = fit.shear_rate(frac * draws[:, 2], *draws.T)
                q16, q84 = np.percentile(draws[:, 1] / (draws[:, 0] * gd), [16, 84])
                err = float(0.5 * (q84 - q16))
            self.omega[name] = Fitted(value, err)
        return self

    def lower_bound(self, fit: ModifiedBagnoldFit, errors: tuple[float, ...] | None = None,
                    level: float = 0.05) -> dict[str, float]:  # fmt: skip
        """Omega's one-sided lower bound at each height: the ``level`` quantile of Omega over
        draws of (kappa, beta, h) where a draw with kappa <= 0 counts as Omega = inf (no
        Bagnold term left) and one with beta < 0 as 0. Where kappa is zero within its errors
        (a Bingham-like flowing layer) Omega has no value but still this bound: Fig. 6's
        arrows; OMEGA_BOUND_CAP where the quantile is infinite. ``errors``: the parameters'
        errors to draw with (say the jackknife's where larger than the fit's); the fit's
        correlations are kept. NaN where the fit gave no
        covariance."""
        cov = np.asarray(fit.covariance, float)
        if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
            return {name: math.nan for name, _ in OMEGA_HEIGHTS}
        sd = np.sqrt(np.diag(cov))
        if errors is not None:
            want = np.array([e if e is not None and np.isfinite(e) and e > 0 else s_
                             for e, s_ in zip(errors[: sd.size], sd, strict=True)])  # fmt: skip
            cov = cov * np.outer(want / sd, want / sd)
        k, b, h = self._draws(fit, cov).T
        out = {}
        for name, frac in OMEGA_HEIGHTS:
            om = np.full(k.size, math.inf)
            ok = k > 0
            gd = fit.shear_rate(frac * h[ok], k[ok], np.maximum(b[ok], 0.0), h[ok])
            with np.errstate(divide="ignore", invalid="ignore"):
                om[ok] = np.where(gd > 0, np.maximum(b[ok], 0.0) / (k[ok] * gd), math.inf)
            out[name] = min(float(np.quantile(om, level)), OMEGA_BOUND_CAP)
        return out

    def to_dict(self) -> dict[str, Any]:
        return _omega_items(self.omega)


def _omega_items(omega: dict[str, Fitted]) -> dict[str, Any]:
    # {'h/4': Fitted, ...} as the summary holds it: values and errors apart.
    return {"omega": {h: o.value for h, o in omega.items()},
            "omega_err": {h: o.err for h, o in omega.items()}}


def _above(f: np.ndarray, z: np.ndarray) -> np.ndarray:
    # int_z^top f dz' at the bin centres.
    dz = np.gradient(z)
    return np.cumsum((f * dz)[::-1])[::-1] - 0.5 * f * dz


def momentum_balance(p: Profile, theta_deg: float, surface_height: float) -> dict[str, float]:
    """Measured stress against the momentum balance (SPEC §6): sigma_zz = g cos(theta) int_z rho,
    tau = g sin(theta) int_z rho in steady state, and, for a flow that is still accelerating
    (``*_inertial``), the balance of the layer above z with its rate of change of momentum and
    the momentum the mean flow carries through the plane:
    tau = int_z [rho g sin(theta) - d(rho v_x)/dt] + rho v_x v_z and
    sigma_zz = int_z [rho g cos(theta) + d(rho v_z)/dt] - rho v_z^2.
    The rates come from the momentum at the two ends of the averaged span; the flux terms are
    there because eq. 8's kinetic stress is taken about the mean velocity, and a bed that
    dilates as it speeds up has v_z > 0 (in the 30 deg quick job they are most of the top's
    shear traction: 0.15-0.25 m g / d^2). Returns the largest and rms relative deviations in
    the bulk (1 d above the base to 2 d below the surface)."""
    assert p.tau is not None and p.szz is not None
    th = math.radians(theta_deg)
    dmom = p.extra.get("dmom_dt", np.zeros_like(p.z))
    dmomz = p.extra.get("dmomz_dt", np.zeros_like(p.z))
    vz = p.extra.get("vz", np.zeros_like(p.z))
    flux_x, flux_z = p.rho * p.vx * vz, p.rho * vz * vz
    sel = (p.z > 1.0) & (p.z < surface_height - 2.0)
    out: dict[str, float] = {}
    for name, meas, pred in (
        ("tau", p.tau, math.sin(th) * _above(p.rho, p.z)),
        ("tau_inertial", p.tau, _above(p.rho * math.sin(th) - dmom, p.z) + flux_x),
        ("szz", p.szz, math.cos(th) * _above(p.rho, p.z)),
        ("szz_inertial", p.szz, _above(p.rho * math.cos(th) + dmomz, p.z) - flux_z),
    ):
        if sel.sum() == 0 or not np.all(pred[sel] > 0):
            out[f"{name}_max_rel_dev"] = math.nan
            out[f"{name}_rms_rel_dev"] = math.nan
            continue
        dev = meas[sel] / pred[sel] - 1.0
        out[f"{name}_max_rel_dev"] = float(np.abs(dev).max())
        out[f"{name}_rms_rel_dev"] = float(np.sqrt(np.mean(dev**2)))
    return out


@dataclass
class StressFit(Analysis):
    """tau - tau_c = kappa gdot^2 + beta gdot fitted to the measured shear traction of the
    flowing layer (1.5 d above the base to 0.5 d below h_flow, where gdot > 0), tau_c the
    traction at the plug interface z = h_flow: the constitutive law read off the stress, not
    the velocity. ``fitted`` is False where under 3 bins take part. ``omega``: eq. 14's
    Omega = beta / (kappa gdot) from these kappa and beta and the measured gdot at h_flow/4,
    h_flow/2, 3 h_flow/4, an estimate independent of the velocity fit (error by linear
    propagation, the fit's kappa-beta covariance kept)."""

    fitted = result("whether enough bins took part")
    kappa = result("Fitted kappa [m/d]")
    beta = result("Fitted beta [m/(d tau)]")
    tau_c = result("yield traction at the plug interface [m g/d^2]")
    rms_residual = result("rms of the fit's residual [m g/d^2]")
    omega = result("{'h/4': Fitted, 'h/2': ..., '3h/4': ...} (dimensionless)")

    def compute(self, p: Profile, h_flow: float) -> StressFit:
        assert p.tau is not None
        g = p.shear_rate()
        sel = (p.z > 1.5) & (p.z < h_flow - 0.5) & (g > 0)
        self.tau_c = float(np.interp(h_flow, p.z, p.tau))
        self.fitted = bool(sel.sum() >= 3)
        self.kappa = self.beta = NAN
        self.rms_residual = math.nan
        self.omega = {name: NAN for name, _ in OMEGA_HEIGHTS}
        if self.fitted:
            coef, e, rms, cov = linear_fit(np.column_stack([g[sel] ** 2, g[sel]]),
                                           p.tau[sel] - self.tau_c, with_cov=True)  # fmt: skip
            self.kappa = Fitted(float(coef[0]), float(e[0]))
            self.beta = Fitted(float(coef[1]), float(e[1]))
            self.rms_residual = rms
            k, b = coef
            for name, frac in OMEGA_HEIGHTS:
                gd = float(np.interp(frac * h_flow, p.z, g))
                if k > 0 and gd > 0:
                    om = b / (k * gd)
                    grad = np.array([-om / k, 1.0 / (k * gd)])  # dOmega / d(kappa, beta)
                    self.omega[name] = Fitted(float(om), float(np.sqrt(max(grad @ cov @ grad,
                                                                           0.0))))  # fmt: skip
        return self

    def to_dict(self) -> dict[str, Any]:
        if not self.fitted:
            return {}
        return {**self.kappa.items("kappa"), **self.beta.items("beta"), "tau_c": self.tau_c,
                "rms_residual": self.rms_residual, **_omega_items(self.omega)}


@dataclass
class _IFit(Analysis):
    # A straight line in the inertial number I over the bins of ``StressRheology.mu_I``.
    sign = 1.0  # +1: y = c0 + c1 I; -1: y = c0 - c1 I
    names = ("", "")

    fitted = result("whether 4 or more bins took part")
    coef = result("(Fitted c0, Fitted c1)")
    I_min = result("smallest I of the bins")
    I_max = result("largest I of the bins")
    rms_residual = result("rms of the fit's residual")

    def compute(self, inertial: np.ndarray, y: np.ndarray) -> _IFit:
        self.fitted = bool(inertial.size >= 4)
        self.coef = (NAN, NAN)
        self.I_min = self.I_max = self.rms_residual = math.nan
        if self.fitted:
            c, e, rms = linear_fit(np.column_stack([np.ones(inertial.size),
                                                    self.sign * inertial]), y)  # fmt: skip
            self.coef = (Fitted(float(c[0]), float(e[0])), Fitted(float(c[1]), float(e[1])))
            self.I_min, self.I_max = float(inertial.min()), float(inertial.max())
            self.rms_residual = rms
        return self

    def to_dict(self) -> dict[str, Any]:
        if not self.fitted:
            return {}
        return {**self.coef[0].items(self.names[0]), **self.coef[1].items(self.names[1]),
                "I_min": self.I_min, "I_max": self.I_max, "rms_residual": self.rms_residual}


class FrictionLaw(_IFit):
    """The local friction law mu = mu_0 + a I (``mu_0``, ``a``: Fitted); with cohesion mu_0
    also holds the cohesive part tau_c / sigma_zz, so it is not a grain friction."""

    names = ("mu_0", "a")

    @property
    def mu_0(self) -> Fitted:
        return self.coef[0]

    @property
    def a(self) -> Fitted:
        return self.coef[1]


class DilatancyLaw(_IFit):
    """The dilatancy law phi = phi_0 - b I (GDR MiDi, Eur. Phys. J. E 14, 341 (2004)):
    phi_0 is the volume fraction where the shear stops (I -> 0), so b I_max
    (``contrast_max``) is the most a plug can exceed the flow's most dilated phi by."""

    sign = -1.0
    names = ("phi_0", "b")

    @property
    def phi_0(self) -> Fitted:
        return self.coef[0]

    @property
    def b(self) -> Fitted:
        return self.coef[1]

    def to_dict(self) -> dict[str, Any]:
        out = super().to_dict()
        if out:
            rms = out.pop("rms_residual")
            out.update(contrast_max=float(self.b.value * self.I_max), rms_residual=rms)
        return out


def cohesion_number(f_max: float, szz: Any) -> np.ndarray:
    """Coh = F_max / (d^2 sigma_zz) (SPEC §7): the peak cohesive force [m g] against the
    normal force on a grain's cross-section; ``szz`` in m g / d^2."""
    return f_max / np.asarray(szz, float)


@dataclass
class StressRheology(Analysis):
    """Rheology from the measured stress (beyond the paper, SPEC §7), over the flowing layer's
    bins: mu = tau / sigma_zz against I = gdot d / sqrt(sigma_zz / rho_s) per bin (``mu_I``),
    and three fits, one class each: :class:`StressFit` (``stress``), :class:`FrictionLaw`
    (``friction``) and :class:`DilatancyLaw` (``dilatancy``); ``direct``, ``mu_I_fit`` and
    ``phi_I`` are their ``to_dict()``, as summary.json holds them."""

    mu_I = result("per flowing bin: z, I, mu, phi, shear_rate, tau, szz, coh (dict of lists)")
    stress = result("StressFit")
    friction = result("FrictionLaw")
    dilatancy = result("DilatancyLaw")

    def compute(self, p: Profile, h_flow: float, f_max: float = 0.0) -> StressRheology:
        """``f_max``: the peak cohesive force [m g], for the bins' cohesion number."""
        assert p.tau is not None and p.szz is not None
        self.stress = StressFit().compute(p, h_flow)
        g = p.shear_rate()
        ok = (p.z > 1.5) & (p.z < h_flow - 0.5) & (g > 0) & (p.szz > 0)
        mu = p.tau[ok] / p.szz[ok]
        inertial = g[ok] / np.sqrt(p.szz[ok] / RHO_S)
        self.mu_I = {"z": p.z[ok].tolist(), "I": inertial.tolist(), "mu": mu.tolist(),
                     "phi": p.phi[ok].tolist(), "shear_rate": g[ok].tolist(),
                     "tau": p.tau[ok].tolist(), "szz": p.szz[ok].tolist(),
                     "coh": cohesion_number(f_max, p.szz[ok]).tolist()}  # fmt: skip
        self.friction = FrictionLaw().compute(inertial, mu)
        self.dilatancy = DilatancyLaw().compute(inertial, p.phi[ok])
        return self

    @property
    def direct(self) -> dict[str, Any]:
        return self.stress.to_dict()

    @property
    def mu_I_fit(self) -> dict[str, Any]:
        return self.friction.to_dict()

    @property
    def phi_I(self) -> dict[str, Any]:
        return self.dilatancy.to_dict()


def linear_fit(X: np.ndarray, y: np.ndarray, with_cov: bool = False) -> tuple[Any, ...]:
    """Least squares y ~ X c: the coefficients, their standard errors (from the residuals'
    variance) and the rms residual; with ``with_cov`` the covariance too."""
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    res = y - X @ coef
    cov = np.linalg.pinv(X.T @ X) * float(res @ res) / max(len(y) - X.shape[1], 1)
    out = (coef, np.sqrt(np.abs(np.diag(cov))), float(np.sqrt(np.mean(res**2))))
    return (*out, cov) if with_cov else out


# --- contact lifetimes -----------------------------------------------------------------------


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

    Per bin of ``contact_fabric.csv`` (:class:`chuteflow.measure.ContactFabric`): contacts per
    sample, and the fabric <n n>'s major axis [deg from the flow direction towards +z] and
    anisotropy f = (l+ - l-) / (l+ + l-) in the x-z plane (:func:`_fabric_axis`); beside them
    the contact stress's (eq. 8's contact part, its symmetric part) most compressive axis and
    ratio s = (s1 - s2) / (s1 + s2) in the same plane. Over the flowing layer (the base's top
    to the plug's edge h - w): the fabric of all its contacts, the mean contact stress, their
    axes' difference and ``share`` = f / s. Were every contact to carry the same normal force
    and no tangential one, the contact stress would be the fabric times a constant and share
    would be 1; the stress-force-fabric relation (Rothenburg and Bathurst 1989: s = (a_c + a_n
    + a_t) / 2 to first order, f = a_c / 2) reads the rest as the forces' anisotropies.
    Errors are jackknives over the file's blocks of time (the stress's own error is not in
    them).

    Where the profile has the stress's parts (``sxx_n`` ...: the normal forces alone, and
    those of the pairs in the cohesive gap), the layer's s splits along the stress's axis into
    ``stress_touching_normal`` (the touching pairs' normal forces), ``stress_tangential`` and
    ``stress_gap`` (the gap's pull), each a projection of its part's deviator over the contact
    pressure: they sum to s. ``normal_forces`` = stress_touching_normal - f is what the
    touching normal forces' own anisotropy adds to the fabric's; ``pressure_gap`` the gap's
    share of the contact pressure (negative: a pull).

    ``compute(table, base_top, profile=None, plug_thickness=0)``: the file's columns, the
    base's top [d from the bottom of the base], the window's :class:`Profile` and w [d]."""

    z = result("the bins' centres [d from the top of the base]")
    contacts = result("contacts per sample per bin")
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
