"""The flow regime from the kinetic-energy series (paper §III, SPEC §5.4): the window's
trend, the judge of a running flow (``run.until = "steady"``), the end-of-run rule and
the approach fit that extrapolates the steady KE."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..constants import STEADY_TOL
from ..results import NAN, Fitted, result
from .base import Analysis, linear_fit, normal_inverse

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
    #: standard error of ``ke_per_grain`` from the window's block means (AR(1)-scaled,
    #: :func:`mean_with_error`); NaN with under 3 blocks. The analysis widens it with the
    #: approach fit's (:attr:`ApproachFit.window_ke_err`, :attr:`ApproachFit.wander`).
    ke_per_grain_err: float = math.nan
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
        mean_err = mean_with_error(tw, ew, APPROACH_BLOCK)[1]
        if mean < NO_FLOW_KE or rel < -tol:
            regime = "no_flow"
        elif rel > tol:
            regime = "unstable"
        else:
            regime = "steady"
        return cls(regime, rel, mean, (float(tw[0]), float(tw[-1])), err, tol,
                   "arrest" if mean < NO_FLOW_KE else "trend",
                   ke_per_grain_err=mean_err)  # fmt: skip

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
                "ke_per_grain": self.ke_per_grain, "ke_per_grain_err": self.ke_per_grain_err,
                "window": list(self.window),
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
    spread (:func:`_spread`: half their range, wild spans left out) and their median
    statistical error (from the fit's covariance, the residuals giving the noise, scaled by
    their lag-1 autocorrelation; for T the Delta chi^2 = 1 range) in quadrature.
    ``gap_range``, which the ``levelled`` state reads, spans every span's estimate. ``state``:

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
    window_ke_err = result("standard error of the window's mean KE [m g d] from its number "
                           "of blocks and the block means' scatter and correlation (the AR(1) "
                           "factor) measured on the residuals about the longest span's fit: a "
                           "window alone has too few blocks to see either (NaN without a "
                           "levelling-off)")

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
        self.wander, self.wander_stretches, self.window_ke_err = math.nan, 0, math.nan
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
            e = np.array([err(s) for s in seen], float)
            stat = float(np.nanmedian(e))
            return Fitted(float(np.nanmedian(v)), math.hypot(stat, _spread(v, e))), stat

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
            self._measure_scatter(tb, eb, seen, block_means(t[inw], e[inw], self.block)[1].size)
        return self

    def _measure_scatter(self, tb: np.ndarray, eb: np.ndarray, seen: list[dict[str, Any]],
                         window_blocks: int) -> None:  # fmt: skip
        # Both from the residuals about the longest span's fit, which has the most blocks.
        # ``wander``: the longest span has the most window-length stretches. Its fit's three
        # parameters vary on the scale of the span and take out some of the wander too: the
        # scatter of the stretches' means has n - 3 degrees of freedom (calibrated on AR(1)
        # series, tests).
        # ``window_ke_err``: a 60 tau window has 12 blocks of 5 tau; correlated over a few
        # blocks, their scatter and lag-1 correlation are both biased low from so few (the
        # mean's error from them held the true mean in 59 % of AR(1) series with a 15 tau
        # correlation time). Both come from these residuals instead: 67 % there, 59-80 % for
        # correlation times of 1-30 tau (tests).
        s = _longest(seen)
        sel = tb >= s["t_from"] - 1e-9
        r = eb[sel] - _span_curve(s, tb[sel])
        m = max(int(round((self.window[1] - self.window[0]) / self.block)), 1)
        n = r.size // m
        self.wander_stretches = int(n)
        if n >= 4 and s["ke_inf"] > 0:
            means = r[r.size - n * m:].reshape(n, m).mean(axis=1)
            self.wander = float(np.std(means, ddof=3)) / s["ke_inf"]
        if window_blocks >= 1 and r.size > 3:
            self.window_ke_err = float(np.std(r, ddof=3)) * math.sqrt(
                _ar1_factor(r) / window_blocks)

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

    def holds_level(self, a: float, b: float, tol: float) -> bool:
        """Whether (a, b) [tau] belongs to the same levelled flow as the window: the mean of
        :meth:`longest_curve` over it within ``tol`` of its mean over the window (a stretch of
        a flow still approaching is a different flow)."""
        w0, w1 = self.window
        ref = float(np.mean(self.longest_curve(np.linspace(w0, w1, 21))))
        c = float(np.mean(self.longest_curve(np.linspace(a, b, 21))))
        return math.isfinite(c) and abs(c / ref - 1.0) <= tol

    def to_dict(self) -> dict[str, Any]:
        return {"state": self.state, **self.gap.items("gap"), "gap_range": list(self.gap_range),
                **self.ke_inf.items("ke_inf"), **self.relaxation_time.items("relaxation_time"),
                "window": list(self.window), "spans": [s["span"] for s in self.per_span],
                "gap_by_span": [s["gap"] for s in self.per_span], "wander": self.wander,
                "wander_stretches": self.wander_stretches,
                "window_ke_err": self.window_ke_err}  # fmt: skip


def _spread(v: np.ndarray, e: np.ndarray) -> float:
    """The spans' systematic error: half the range of their estimates ``v``, leaving out those
    whose own statistical error ``e`` is over 3 times the spans' median error. A span reaching
    back into the flow's mobilisation can fit a relaxation time of thousands of tau and
    extrapolate a steady KE several times too large, with an error as large: with it, half
    the range made the gap's error 0.3-0.4 in 4 of 13 steady runs (reports/replicates), five
    times the gap's scatter between their realisations."""
    ok = np.isfinite(v) & np.isfinite(e)
    if ok.sum() < 2:
        return 0.0
    v, e = v[ok], e[ok]
    v = v[e <= 3.0 * float(np.median(e))]
    return 0.5 * float(v.max() - v.min()) if v.size >= 2 else 0.0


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


def autocorrelation(series: list[np.ndarray]) -> np.ndarray:
    """rho_k for k = 0 .. n - 1 (n the longest series) of one or more series, each about its
    own mean, their autocovariances pooled by pairs (the series of 4 or more samples; rho_0
    = 1): what :func:`integrated_time` sums."""
    xs = [np.asarray(x, float) - float(np.mean(x)) for x in series if np.size(x) >= 4]
    if not xs:
        raise ValueError("no series of 4 or more samples")
    n_max = max(x.size for x in xs)
    cov, pairs = np.zeros(n_max), np.zeros(n_max)
    for x in xs:
        f = np.fft.rfft(x, 2 * x.size)
        cov[: x.size] += np.fft.irfft(f * np.conj(f))[: x.size]
        pairs[: x.size] += np.arange(x.size, 0, -1)
    return cov / pairs / (cov[0] / pairs[0])


def integrated_time(series: list[np.ndarray], dt: float, c: float = 5.0,
                    corrected: bool = True) -> tuple[float, int]:  # fmt: skip
    """The integrated autocorrelation time T_int = dt (1 + 2 sum_k rho_k) [tau] of one or more
    stationary series sampled every ``dt`` [tau], each about its own mean (so a level that
    differs between series is not counted as correlation), their autocovariances pooled by
    pairs. The sum runs to the smallest lag M with M >= c (1 + 2 sum) / 2 (Sokal's window).
    About its own mean a series of n samples loses the variance of that mean, s^2 T_int /
    (n dt), from every lag's autocovariance: summed to M that is (2M + 1) / n of T_int, so
    T_int is the sum divided by 1 - (2M + 1) / n (n the series' mean length; on AR(1) series
    4 x 260 tau long, correlated over 15 tau, 20 tau without this, 35 +- 21 with it, 30
    true). The mean of a stretch of length T then has the error sd sqrt(T_int / T) (for an
    AR(1) series with lag-1 correlation rho, T_int = dt (1 + rho) / (1 - rho)).
    ``corrected=False``: the plain sum, biased low. Where 2M + 1 nears n the correction grows
    large and uncertain: the series are too short for their correlation. Returns (T_int,
    M); a series too short for its window gives M at half its length."""
    rho = autocorrelation(series)
    n_max = rho.size
    n_mean = float(np.mean([np.size(x) for x in series if np.size(x) >= 4]))
    total, m = 1.0, n_max // 2
    for k in range(1, n_max // 2):
        total += 2.0 * rho[k]
        if k >= c * total / 2.0:
            m = k
            break
    factor = 1.0 / (1.0 - (2 * m + 1) / n_mean) if corrected else 1.0
    return float(dt * max(total * factor, 1.0)), m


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
    dk = math.sqrt(max(normal_inverse(J)[0, 0] * s2, 0.0))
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
