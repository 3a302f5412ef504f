"""Analysis (SPEC §7): fits against a numerically integrated constitutive law, the plug finder on
a known step, the regime rule, and the analyze command."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import ke_series
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

from chuteflow import cli
from chuteflow.analysis import (
    OMEGA_BOUND_CAP,
    ApproachFit,
    BagnoldFit,
    JackknifeErrors,
    ModifiedBagnoldFit,
    OmegaRatio,
    PlugDensity,
    PlugFinder,
    PlugHistory,
    Profile,
    Regime,
    StressFit,
    StressRheology,
    WindowScatter,
    autocorrelation,
    average_windows,
    bagnold_velocity,
    integrated_time,
    kappa_resolved,
    linear_share,
    modified_bagnold_rate,
    modified_bagnold_velocity,
    momentum_balance,
    plug_eq11,
)
from chuteflow.analysis.base import normal_inverse
from chuteflow.analyze import omega_text, settle_omega, summarize
from chuteflow.constants import RHO_S
from chuteflow.results import Fitted, assign, lookup

THETA = 24.0
PHI = 0.58
C = PHI * RHO_S * math.sin(math.radians(THETA))


def integrate_law(kappa, beta, H, w, v_slip=0.3, dz=0.5):
    """v(z) by integrating dv/dz = gdot, gdot the root of kappa g^2 + beta g = c (h - z)
    (found numerically, not from the closed form), plug above h = H - w."""
    h = H - w

    def rate(z):
        rhs = C * max(h - z, 0.0)
        if rhs == 0.0:
            return 0.0
        return brentq(lambda g: kappa * g * g + beta * g - rhs, 0.0, 1e4, xtol=1e-14)

    z = np.arange(0.25, H, dz)
    sol = solve_ivp(lambda zz, v: [rate(zz)], (0.0, z[-1]), [v_slip], t_eval=z, rtol=1e-10,
                    atol=1e-12)  # fmt: skip
    return z, sol.y[0]


def bed(z, H, w=0.0, jump=0.0):
    """phi(z): bulk 0.58, a plug step of ``jump`` at H - w, a free surface at H."""
    phi = PHI + (0.5 * jump * (1 + np.tanh((z - (H - w)) / 1.0)) if w > 0 else 0.0)
    return phi * 0.5 * (1 - np.tanh((z - H) / 0.4))


@pytest.mark.parametrize("kappa,beta,w", [(2.0, 0.0, 0.0), (1.5, 4.0, 0.0), (3.0, 6.0, 12.0)])
def test_fits_recover_kappa_and_beta_from_integrated_constitutive_law(kappa, beta, w):
    H = 40.0
    z, v = integrate_law(kappa, beta, H, w)
    # Extend above the surface with empty bins, as a measured profile would have.
    zz = np.concatenate([z, np.arange(z[-1] + 0.5, H + 5, 0.5)])
    vv = np.concatenate([v, np.full(zz.size - z.size, v[-1])])
    p = Profile(z=zz, phi=bed(zz, H), vx=vv)
    bag = BagnoldFit().compute(p, THETA, surface_height=H)
    mod = ModifiedBagnoldFit().compute(p, THETA, plug_thickness=w, surface_height=H)
    omega = OmegaRatio().compute(mod).omega
    m = mod.to_dict()
    assert m["kappa"] == pytest.approx(kappa, rel=1e-3)
    assert m["beta"] == pytest.approx(beta, rel=1e-3, abs=1e-3 * kappa)
    assert m["rms_residual"] < 1e-4 * v.max()
    if beta == 0.0 and w == 0.0:
        assert bag.kappa.value == pytest.approx(kappa, rel=1e-3)
    if beta > 0:
        # Omega = beta / (kappa gdot) at h/2 against the law's own gdot there.
        h = H - w
        g = brentq(lambda g: kappa * g * g + beta * g - C * h / 2, 0, 1e4)
        assert omega["h/2"].value == pytest.approx(beta / (kappa * g), rel=1e-2)
        # The depth below the plug where the two terms of the stress are equal.
        assert m["linear_layer"] == pytest.approx(2 * beta**2 / (kappa * C), rel=1e-2)
        # Bagnold alone cannot fit it: its residual is much larger.
        assert bag.rms_residual > 10 * m["rms_residual"]


def test_plug_finder_recovers_a_known_volume_fraction_step():
    H, w = 40.0, 12.0
    z = np.arange(0.5, 46, 1.0)
    phi = bed(z, H, w=w, jump=0.025) + np.random.default_rng(0).normal(0, 0.002, z.size)
    zl, vl = integrate_law(2.0, 3.0, H, w, dz=1.0)
    vx = np.interp(z, zl, vl)
    plug = PlugFinder().compute(Profile(z=z, phi=phi, vx=vx))
    assert plug.method == "volume_fraction_step"
    assert plug.surface_height == pytest.approx(H, abs=0.3)
    assert plug.plug_thickness == pytest.approx(w, abs=1.0)
    assert 0.02 < plug.plug_thickness_err < 0.5  # the place of a step 1 d wide
    assert plug.plug_edge == pytest.approx(1.0, abs=0.3)
    assert plug.phi_step["jump"] == pytest.approx(0.025, rel=0.2)
    # The shear-rate criterion sees the same plug.
    assert plug.velocity_plug == pytest.approx(w, abs=2.5)


def test_plug_finder_falls_back_to_shear_rate_without_a_step():
    H, w = 40.0, 10.0
    z = np.arange(0.5, 46, 1.0)
    zl, vl = integrate_law(2.0, 3.0, H, w, dz=1.0)
    plug = PlugFinder().compute(Profile(z=z, phi=bed(z, H), vx=np.interp(z, zl, vl)))
    assert plug.method == "shear_rate"
    assert plug.plug_thickness == pytest.approx(w, abs=2.5)


def test_velocity_plug_moves_with_the_plug_between_bin_centres():
    # The threshold's crossing is found between bin centres: a plug 0.25 d thicker gives a
    # w_v 0.25 d larger, not the same bin or the next (w_v, and h with it, moved by whole bins).
    H, z = 40.0, np.arange(0.5, 46, 1.0)
    wv = []
    for w in (10.0, 10.25, 10.5, 10.75):
        zl, vl = integrate_law(2.0, 3.0, H, w, dz=0.05)
        plug = PlugFinder().compute(Profile(z=z, phi=bed(z, H), vx=np.interp(z, zl, vl)))
        lo, hi = plug.velocity_plug_range
        assert lo < plug.velocity_plug < hi
        assert plug.plug_edge == pytest.approx(0.5 * (hi - lo))
        wv.append(plug.velocity_plug)
    assert np.diff(wv) == pytest.approx([0.25] * 3, abs=0.08)


def test_plug_thickness_err_is_the_scatter_of_the_interfaces_place_not_its_width():
    # Realisations of one noisy bed: the quoted error of w is that of its place (the spread
    # of w between them), where the edge's width, quoted before, was several times that.
    H, w = 40.0, 12.0
    z = np.arange(0.5, 46, 1.0)
    step = {"w": [], "err": []}
    for seed in range(24):
        phi = bed(z, H, w=w, jump=0.025) + np.random.default_rng(seed).normal(0, 0.002, z.size)
        plug = PlugFinder().compute(Profile(z=z, phi=phi, vx=np.zeros_like(z)))
        assert plug.method == "volume_fraction_step"
        step["w"].append(plug.plug_thickness)
        step["err"].append(plug.plug_thickness_err)
    assert 0.5 < np.median(step["err"]) / np.std(step["w"], ddof=1) < 2.0
    assert plug.plug_edge > 3 * np.std(step["w"], ddof=1)

    from chuteflow.analyze import jackknife_errors, summarize

    zl, vl = integrate_law(2.0, 3.0, H, 10.0, dz=0.05)
    ws, errs, edges = [], [], []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        noise = rng.normal(0, 0.003, (60, z.size))

        def vx(zz, t, noise=noise):
            return np.interp(zz, zl, vl) * (1 + noise[int(t)]) * (zz < H)

        prof = windows(lambda zz, t, k: bed(zz, H), vx)
        s, _ = summarize(average_windows(prof, -math.inf, 0.0), THETA, 0.0, 0.01)
        s["jackknife"] = jackknife_errors(s, prof, -math.inf, math.inf, 0.0, THETA, 0.0, 0.01)
        assert s["plug_method"] == "shear_rate"
        ws.append(s["plug_thickness"])
        errs.append(s["plug_thickness_err"])
        edges.append(s["plug_edge"])
    scatter = np.std(ws, ddof=1)
    assert 0.5 < np.median(errs) / scatter < 2.5
    assert np.median(edges) > 2 * np.median(errs)


@pytest.mark.parametrize("kappa,beta,w", [(1.5, 4.0, 12.0), (1.0, 6.0, 6.3)])
def test_free_h_fit_recovers_the_law_where_a_threshold_plug_biases_it(kappa, beta, w):
    # The exact law with a rigid plug, in 1 d bins. The shear-rate threshold puts the plug
    # where gdot is a tenth of its maximum, over a d below h: with h fixed there the fit
    # finds Omega far too low. With h fitted (the law's own yield point) it is exact, and
    # summarize fits h where the plug came from the shear rate.
    H, z = 40.0, np.arange(0.5, 46, 1.0)
    zl, vl = integrate_law(kappa, beta, H, w, dz=0.05)
    p = Profile(z=z, phi=bed(z, H), vx=np.interp(z, zl, vl))
    plug = PlugFinder().compute(p)
    assert plug.method == "shear_rate" and plug.plug_thickness > w + 1.0
    h = H - w
    g = brentq(lambda g: kappa * g * g + beta * g - C * h / 2, 0, 1e4)
    truth = beta / (kappa * g)
    fixed = ModifiedBagnoldFit().compute(p, THETA, plug.plug_thickness, plug.surface_height)
    assert OmegaRatio().compute(fixed).omega["h/2"].value < 0.6 * truth
    free = ModifiedBagnoldFit(free_h=True).compute(p, THETA, plug.plug_thickness,
                                                   plug.surface_height)  # fmt: skip
    assert free.h == pytest.approx(h, abs=0.1)
    assert free.kappa.value == pytest.approx(kappa, rel=0.02)
    assert free.beta.value == pytest.approx(beta, rel=0.02)
    assert OmegaRatio().compute(free).omega["h/2"].value == pytest.approx(truth, rel=0.03)
    s, _ = summarize(p, THETA, 0.1, 0.01)
    assert s["modified_bagnold"]["h_from"] == "fit"
    assert s["flowing_thickness"] == pytest.approx(h, abs=0.1)
    assert s["omega"]["h/2"] == pytest.approx(truth, rel=0.03)


def test_omega_lower_bound_covers_the_truth_and_bounds_a_bingham_layer():
    # The exact law with noise of 0.01 sqrt(g d) per bin: Omega's one-sided 95 % bound lies
    # below the true Omega in most noise draws (not half: the fit's value; not all, with a
    # bound near 0 that says nothing). Measured: 50 of 60, as the fit's error is ~10 % below
    # the draws' scatter on 46 bins and the ratio is biased up by a third of it.
    H, z, kappa, beta, w = 40.0, np.arange(0.5, 46, 1.0), 1.5, 4.0, 12.0
    zl, vl = integrate_law(kappa, beta, H, w, dz=0.05)
    v0 = np.interp(z, zl, vl)
    g = brentq(lambda g: kappa * g * g + beta * g - C * (H - w) / 2, 0, 1e4)
    truth = beta / (kappa * g)
    below, bounds = [], []
    for seed in range(60):
        vx = v0 + np.random.default_rng(seed).normal(0.0, 0.01, z.size)
        p = Profile(z=z, phi=bed(z, H), vx=vx, vx_err=np.full(z.size, 0.01))
        mod = ModifiedBagnoldFit(free_h=True).compute(p, THETA, w, H)
        lo = OmegaRatio(draws=1000).lower_bound(mod)["h/2"]
        below.append(lo < truth)
        bounds.append(lo)
    assert 0.8 <= np.mean(below) < 0.99
    assert np.median(bounds) > 0.5 * truth
    # A flowing layer with almost no Bagnold term, and kappa's error (say the jackknife's)
    # twice kappa: Omega has no value, half the draws have kappa <= 0, but it has a bound,
    # far above the Omega of the law above, and a lower one where the errors are larger.
    zl, vl = integrate_law(0.05, 6.0, H, w, dz=0.05)
    vx = np.interp(z, zl, vl) + np.random.default_rng(1).normal(0.0, 0.01, z.size)
    p = Profile(z=z, phi=bed(z, H), vx=vx, vx_err=np.full(z.size, 0.01))
    mod = ModifiedBagnoldFit(free_h=True).compute(p, THETA, w, H)
    errs = (2 * mod.kappa.value, mod.beta.err, mod.h_err)
    lo = OmegaRatio().lower_bound(mod, errs)["h/2"]
    assert 5 * truth < lo < OmegaRatio().compute(mod).omega["h/2"].value
    wider = OmegaRatio().lower_bound(mod, (3 * errs[0], *errs[1:]))["h/2"]
    assert 0 < wider < 0.7 * lo
    # kappa below 0 in nearly every draw: no Bagnold term, the bound is the cap (NumPy's
    # quantile made NaN of two infinite draws).
    mod.kappa = Fitted(-5 * mod.kappa.err, mod.kappa.err)
    assert OmegaRatio().lower_bound(mod)["h/2"] == OMEGA_BOUND_CAP


@pytest.mark.parametrize("kappa,beta", [(1.5, 4.0), (1e-3, 6.0), (1e-7, 6.0), (0.0, 6.0),
                                        (2.0, 0.0), (-0.1, 6.0)])
def test_modified_bagnold_velocity_keeps_its_digits_towards_the_bingham_limit(kappa, beta):
    # Against the shear rate integrated numerically (the rate's own form checked against the
    # quadratic's root): eq. A5's closed form as written subtracted numbers 1e6 times v at
    # kappa = 1e-7 and lost 0.4 % of v, and the fit's error of kappa with it.
    h, z = 25.0, np.linspace(0.0, 30.0, 13)
    g = modified_bagnold_rate(z, kappa, beta, C, h)
    assert np.allclose(kappa * g * g + beta * g, C * np.maximum(h - z, 0), rtol=1e-12)
    want = [quad(lambda x: modified_bagnold_rate(x, kappa, beta, C, h), 0, zi, epsabs=1e-13,
                 epsrel=1e-13)[0] for zi in z]  # fmt: skip
    v = modified_bagnold_velocity(z, kappa, beta, C, h, v_slip=0.3)
    assert v - 0.3 == pytest.approx(want, rel=1e-11, abs=1e-12)
    if kappa == 0:
        zz = np.minimum(z, h)
        assert v - 0.3 == pytest.approx(C * zz * (2 * h - zz) / (2 * beta), rel=1e-14)
    if beta == 0:
        assert v == pytest.approx(bagnold_velocity(z, kappa, C, h, 0.3), rel=1e-13)


def test_linear_share_is_omega_over_one_plus_omega_and_has_an_error_where_omega_has_none():
    # The exact law with noise of 0.01 sqrt(g d) per bin, as above: Omega / (1 + Omega) from
    # the fit, against the law's own beta gdot / (kappa gdot^2 + beta gdot) at h/2.
    H, z, kappa, beta, w = 40.0, np.arange(0.5, 46, 1.0), 1.5, 4.0, 12.0
    zl, vl = integrate_law(kappa, beta, H, w, dz=0.05)
    v0 = np.interp(z, zl, vl)
    g = brentq(lambda g: kappa * g * g + beta * g - C * (H - w) / 2, 0, 1e4)
    truth = beta * g / (kappa * g * g + beta * g)
    assert linear_share(kappa, beta, C, (H - w) / 2) == pytest.approx(truth, rel=1e-12)
    held, pulls = 0, []
    for seed in range(60):
        vx = v0 + np.random.default_rng(seed).normal(0.0, 0.01, z.size)
        p = Profile(z=z, phi=bed(z, H), vx=vx, vx_err=np.full(z.size, 0.01))
        mod = ModifiedBagnoldFit(free_h=True).compute(p, THETA, w, H)
        om = OmegaRatio(draws=1000).compute(mod)
        share, o = om.linear_share["h/2"], om.omega["h/2"].value
        assert share.value == pytest.approx(o / (1 + o), rel=1e-9)
        held += abs(share.value - truth) < share.err
        pulls.append((share.value - truth) / share.err)
    assert 0.55 <= held / 60 <= 0.85, held  # 68 % within one error
    assert abs(np.median(pulls)) < 0.5
    # A flowing layer with almost no Bagnold term, fitted with kappa at its bound 0 (with an
    # error from the law's curvature, not 0: modified_bagnold_velocity keeps its digits
    # there): Omega is a huge number, the share is 1 with an error from the draws of kappa on
    # both sides of 0, and both sides of 1.
    zl, vl = integrate_law(1e-4, 6.0, H, w, dz=0.05)
    vx = np.interp(z, zl, vl) + np.random.default_rng(1).normal(0.0, 0.01, z.size)
    p = Profile(z=z, phi=bed(z, H), vx=vx, vx_err=np.full(z.size, 0.01))
    mod = ModifiedBagnoldFit(free_h=True).compute(p, THETA, w, H)
    om = OmegaRatio(draws=1000).compute(mod)
    share = om.linear_share["h/2"]
    assert mod.kappa.value < 0.1 * mod.kappa.err and 1e-3 < mod.kappa.err < 0.1
    assert om.omega["h/2"].value > 1e6
    assert share.value == pytest.approx(1.0, abs=0.01) and 0.001 < share.err < 0.2
    k, b = OmegaRatio(draws=1000)._draws(mod, mod.covariance)[:, :2].T
    assert (k < 0).mean() > 0.3
    assert linear_share(-1.0, 6.0, C, 10.0) > 1 and np.isnan(linear_share(-1.0, 1.0, C, 10.0))
    assert linear_share(2.0, 0.0, C, 10.0) == 0.0


def test_summary_gives_omega_no_value_where_kappa_is_zero_within_its_error():
    # A flowing layer with almost no Bagnold term: the fit holds kappa at its bound (1e-8),
    # where beta / (kappa gdot) is ~1e10. The summary keeps Omega only where kappa exceeds its
    # error: here its one-sided bound, the linear share near 1 and no linear layer stand for
    # it; on the law above (kappa 1.5) Omega keeps its value, as does the stress fit's.
    H, z, w = 40.0, np.arange(0.5, 46, 1.0), 12.0
    assert kappa_resolved(2.0, 1.0) and kappa_resolved(2.0, None) and kappa_resolved(2.0, math.nan)
    assert not any(kappa_resolved(k, e) for k, e in ((1.0, 1.0), (1e-8, 10.0), (0.0, None),
                                                     (-1.0, 0.1), (None, 1.0), (math.nan, 1.0)))
    for kappa, resolved in ((1e-4, False), (1.5, True)):
        zl, vl = integrate_law(kappa, 6.0 if kappa < 1 else 4.0, H, w, dz=0.05)
        vx = np.interp(z, zl, vl) + np.random.default_rng(1).normal(0.0, 0.01, z.size)
        p = Profile(z=z, phi=bed(z, H), vx=vx, vx_err=np.full(z.size, 0.01))
        s, objs = summarize(p, THETA, 0.1, 0.01)
        raw = dict(s["omega"])
        settle_omega(s, objs)
        mb = s["modified_bagnold"]
        assert kappa_resolved(mb["kappa"], mb["kappa_err"]) == resolved
        if resolved:
            assert s["omega"] == raw and "linear_layer" in mb
            assert 0 < s["omega_lower"]["h/2"] < s["omega"]["h/2"]
            assert omega_text(s).startswith(f"Omega: h/4 {s['omega']['h/4']:.3g} +- ")
        else:
            assert raw["h/2"] > 1e6 and mb["kappa"] < 1e-6
            assert s["omega"] == dict.fromkeys(raw) and s["omega_err"] == dict.fromkeys(raw)
            assert "linear_layer" not in mb and "linear_layer_err" not in mb
            assert s["omega_lower"]["h/2"] > 10
            assert s["linear_share"]["h/2"] == pytest.approx(1.0, abs=0.01)
            text = omega_text(s)
            assert f"h/2 > {s['omega_lower']['h/2']:.3g}" in text and "kappa is 0" in text
    # The stress fit's Omega goes by its own kappa.
    s = {"modified_bagnold": {"kappa": 2.0, "kappa_err": 0.5}, "omega": {"h/2": 3.0},
         "stress_fit": {"kappa": 1.0, "kappa_err": 4.0, "omega": {"h/2": 9.0},
                        "omega_err": {"h/2": 40.0}}}  # fmt: skip
    settle_omega(s, {})
    assert s["omega"] == {"h/2": 3.0} and s["stress_fit"]["omega"] == {"h/2": None}
    assert s["stress_fit"]["omega_err"] == {"h/2": None}


def test_free_h_fit_holds_h_at_the_surface_where_there_is_no_plug():
    # Bagnold sheared to its surface (no cohesion, no yield point in the bed): the fitted h
    # runs into the surface, so it is held there and the law's other numbers fitted again.
    H, z = 40.0, np.arange(0.5, 46, 1.0)
    zl, vl = integrate_law(2.0, 0.0, H, 0.0, dz=0.05)
    s, _ = summarize(Profile(z=z, phi=bed(z, H), vx=np.interp(z, zl, vl)), THETA, 0.0, 0.01)
    m = s["modified_bagnold"]
    assert m["h_from"] == "surface" and m["h_err"] == 0.0
    assert m["h"] == pytest.approx(s["surface_height"] - 0.5)
    assert m["kappa"] == pytest.approx(2.0, rel=0.05)
    assert s["omega"]["h/2"] == pytest.approx(0.0, abs=0.01)


def test_plug_finder_takes_no_density_change_inside_the_sheared_layer_for_a_plug():
    # A cohesionless flow (no plug: sheared up to its surface) whose bottom 3 d, by the rough
    # base, are looser by 0.009: a resolved step at z = 3 d, but where the shear rate is near
    # its maximum, so not the interface of a plug riding on the flow (the laptop plan's A = 0
    # member at 25 deg showed exactly this and was called a 20 d plug).
    H = 24.0
    z = np.arange(0.5, 30, 1.0)
    phi = np.where(z < H, 0.555 + 0.009 * (z > 3.0), 0.0)
    phi += np.where(z < H, np.random.default_rng(1).normal(0, 0.0005, z.size), 0.0)
    vx = 9.5 * (1.0 - (1.0 - np.minimum(z, H) / H) ** 1.5)  # Bagnold, sheared to the top
    plug = PlugFinder().compute(Profile(z=z, phi=phi, vx=vx))
    assert plug.phi_step["jump"] == pytest.approx(0.009, rel=0.3)
    assert plug.phi_step["shear_rate_at_step"] > 0.5
    assert plug.method == "shear_rate" and plug.plug_thickness < 3.0


def test_plug_finder_takes_no_noisy_gradient_for_a_step():
    H, w = 40.0, 10.0
    z = np.arange(0.5, 46, 1.0)
    rng = np.random.default_rng(3)
    zl, vl = integrate_law(2.0, 3.0, H, w, dz=1.0)
    for seed in range(5):
        noise = np.random.default_rng(seed).normal(0, 0.006, z.size)
        phi = np.where(z < H, 0.575 + 0.0004 * z, 0.0) + np.where(z < H, noise, 0.0)
        plug = PlugFinder().compute(Profile(z=z, phi=phi, vx=np.interp(z, zl, vl)))
        assert plug.method == "shear_rate", (seed, plug.phi_step)
    assert rng is not None


def test_stress_rheology_recovers_the_law_and_the_dilatancy_from_a_measured_profile():
    # A steady bed obeying tau - c w = kappa gdot^2 + beta gdot below a plug, with
    # sigma_zz = tau / tan(theta) and phi = 0.6 - 0.3 I: the direct fit (from the velocity's
    # numerical gradient, not the law's rate) gives kappa, beta and the yield stress; the
    # dilatancy fit gives phi_0 and b.
    kappa, beta, H, w = 2.0, 3.0, 40.0, 10.0
    z, v = integrate_law(kappa, beta, H, w, dz=0.25)
    tau = C * (H - z)
    szz = tau / math.tan(math.radians(THETA))
    h = H - w
    rate = np.array([brentq(lambda g, s=h - zz: kappa * g * g + beta * g - C * s, 0, 1e4)
                     if zz < h else 0.0 for zz in z])  # fmt: skip
    inertial = rate / np.sqrt(szz / RHO_S)
    p = Profile(z=z, phi=0.6 - 0.3 * inertial, vx=v, tau=tau, szz=szz)
    r = StressRheology().compute(p, h_flow=h)
    assert r.direct["kappa"] == pytest.approx(kappa, rel=0.02)
    assert r.direct["beta"] == pytest.approx(beta, rel=0.02)
    assert r.direct["tau_c"] == pytest.approx(C * w, rel=1e-3)
    assert r.phi_I["phi_0"] == pytest.approx(0.6, abs=1e-3)
    assert r.phi_I["b"] == pytest.approx(0.3, rel=0.02)
    assert r.phi_I["contrast_max"] == pytest.approx(0.3 * inertial[z > 1.5].max(), rel=0.03)
    # mu(I): mu = tan(theta) in every flowing bin.
    assert np.allclose(r.mu_I["mu"], math.tan(math.radians(THETA)))
    # Omega from the stress's law and the measured gdot, against the law's own at h/2.
    g = brentq(lambda g: kappa * g * g + beta * g - C * h / 2, 0, 1e4)
    assert r.stress.omega["h/2"].value == pytest.approx(beta / (kappa * g), rel=0.03)
    assert 0 < r.stress.omega["h/2"].err < 0.05 * r.stress.omega["h/2"].value
    assert r.direct["omega"]["3h/4"] > r.direct["omega"]["h/2"] > r.direct["omega"]["h/4"]
    o, share = r.stress.omega["h/2"], r.stress.linear_share["h/2"]
    assert share.value == pytest.approx(o.value / (1 + o.value), rel=1e-9)
    # d share / d Omega = 1 / (1 + Omega)^2: the same linear propagation.
    assert share.err == pytest.approx(o.err / (1 + o.value) ** 2, rel=1e-6)


def test_mu_of_I_fit_recovers_a_friction_law_and_analyze_draws_the_rheology(tmp_path):
    # sigma_zz from a local friction law mu(I) = 0.38 + 0.5 I (solved bin by bin, as I itself
    # depends on sigma_zz), under the shear of the integrated constitutive law.
    kappa, beta, H, w = 2.0, 3.0, 40.0, 10.0
    z, v = integrate_law(kappa, beta, H, w, dz=0.25)
    tau = C * (H - z)
    rate = np.gradient(v, z)
    szz = tau / math.tan(math.radians(THETA))
    for _ in range(100):
        szz = tau / (0.38 + 0.5 * rate / np.sqrt(np.maximum(szz, 1e-12) / RHO_S))
    inertial = rate / np.sqrt(szz / RHO_S)
    phi = 0.6 - 0.3 * inertial
    r = StressRheology().compute(Profile(z=z, phi=phi, vx=v, tau=tau, szz=szz), h_flow=H - w)
    f = r.mu_I_fit
    assert r.friction.mu_0.value == f["mu_0"] and r.friction.a.err == f["a_err"] > 0
    assert f["mu_0"] == pytest.approx(0.38, abs=2e-3)
    assert f["a"] == pytest.approx(0.5, rel=0.03)
    assert f["I_max"] > 0.05
    csv = tmp_path / "prof.csv"
    zz = np.arange(0.25, 46, 0.25)
    cols = [zz, bed(zz, H), np.interp(zz, z, v), np.interp(zz, z, tau, right=0),
            np.interp(zz, z, szz, right=0)]  # fmt: skip
    np.savetxt(csv, np.column_stack(cols), delimiter=",", header="z,phi,vx,tau,szz", comments="")
    out = tmp_path / "an"
    assert cli.main(["analyze", "--profile", str(csv), "--theta", str(THETA), "--A", "0.08",
                     "-o", str(out)]) == 0  # fmt: skip
    s = json.loads((out / "summary.json").read_text())
    assert s["mu_I_fit"]["a"] == pytest.approx(0.5, rel=0.1)
    data = np.genfromtxt(out / "rheology.csv", delimiter=",", names=True)
    assert set(data.dtype.names) == {"z", "shear_rate", "tau", "szz", "I", "mu", "phi", "coh"}
    assert np.allclose(data["mu"], data["tau"] / data["szz"], rtol=1e-6)
    assert np.allclose(data["coh"], 85.78 * 0.08 / data["szz"], rtol=1e-4)  # F_max / sigma_zz
    assert (out / "rheology.png").stat().st_size > 1000


def test_momentum_balance_counts_the_momentum_a_dilating_bed_carries_upward():
    # A bed that dilates as it speeds up (v_z = 0.01 z / H > 0): the layer above z also gains
    # the x-momentum rho v_x v_z carried through the plane (eq. 8's kinetic stress is about the
    # mean velocity, so it is not in tau), and loses rho v_z^2 of z-momentum.
    H, th = 40.0, math.radians(30.0)
    z = np.arange(0.5, H + 6, 1.0)
    phi = bed(z, H)
    rho, vx, vz = phi * RHO_S, 0.5 * z, 0.01 * z / H
    above = np.array([np.sum((rho * 1.0)[k + 1:]) + 0.5 * rho[k] for k in range(z.size)])
    p = Profile(z=z, phi=phi, vx=vx, tau=math.sin(th) * above + rho * vx * vz,
                szz=math.cos(th) * above - rho * vz**2,
                extra={"vz": vz, "dmom_dt": 0 * z, "dmomz_dt": 0 * z})  # fmt: skip
    m = momentum_balance(p, 30.0, H)
    assert m["tau_inertial_max_rel_dev"] < 0.01 and m["szz_inertial_max_rel_dev"] < 0.01
    assert m["tau_max_rel_dev"] > 0.1  # without the flux the top's traction is off


def windows(phi_of, vx_of, t_end=60.0, dt=1.0):
    """A ``profiles.csv`` as read: one window per ``dt`` tau, 1 d bins to z = 46 d, phi and v_x
    from the callables (of z and the window's mid-time), no stress."""
    z = np.arange(0.5, 46, 1.0)
    cols = {k: [] for k in ("window", "t_start", "t_end", "z", "phi", "vx", "vz", "szz", "szx",
                            "sxz", "T", "coordination", "rho")}  # fmt: skip
    for k, t0 in enumerate(np.arange(0.0, t_end - 1e-9, dt)):
        phi = phi_of(z, t0 + 0.5 * dt, k)
        vals = {"window": k, "t_start": t0, "t_end": t0 + dt, "z": z, "phi": phi,
                "vx": vx_of(z, t0 + 0.5 * dt), "vz": 0.0, "szz": np.nan, "szx": np.nan,
                "sxz": np.nan, "T": 0.0, "coordination": 0.0, "rho": phi * RHO_S}  # fmt: skip
        for key, v in vals.items():
            cols[key].append(np.broadcast_to(np.asarray(v, float), z.shape))
    return {k: np.concatenate(v) for k, v in cols.items()}


@pytest.mark.parametrize("jump", [0.023, 0.0])
def test_plug_density_sees_the_papers_4_percent_and_no_jump_without_a_plug(jump):
    # A plug 10 d thick, 4 % denser (the paper's size, §III.A), under time noise per window and
    # a frozen layering of the packing (fixed per bin: a solid plug keeps its layers).
    H, w = 40.0, 10.0
    frozen = np.random.default_rng(1).normal(0, 0.005, 46)
    rng = np.random.default_rng(2)
    zl, vl = integrate_law(2.0, 3.0, H, w, dz=1.0)
    prof = windows(lambda z, t, k: bed(z, H, w=w, jump=jump) + np.where(z < H, frozen, 0)
                   + rng.normal(0, 0.001, z.size), lambda z, t: np.interp(z, zl, vl))  # fmt: skip
    p = average_windows(prof, 0.0, 0.0)
    plug = PlugFinder().compute(p)
    d = PlugDensity().compute(p, plug.surface_height, plug.velocity_plug)
    assert d.layers[2] == pytest.approx(H - 1.5, abs=0.3)
    assert d.layers[1] == pytest.approx(H - w, abs=2.5)
    if jump:
        assert d.jump == pytest.approx(jump, rel=0.25)
        assert d.significance > 5
    else:
        # The frozen layering is not mistaken for a jump: it is in the error.
        assert abs(d.significance) < 3
        assert d.jump_err > 0.5 * 0.005 / math.sqrt(d.layers[2] - d.layers[1])


def test_plug_history_recovers_a_growing_plug_and_a_settled_one():
    H = 40.0
    rng = np.random.default_rng(4)
    laws = {w: integrate_law(2.0, 3.0, H, w, dz=0.5) for w in np.arange(2.0, 16.5, 0.5)}

    def vx(rate):
        def f(z, t):
            w = min(laws, key=lambda ww: abs(ww - (4.0 + rate * t)))
            return np.interp(z, *laws[w])
        return f

    phi = lambda z, t, k: bed(z, H) + rng.normal(0, 0.002, z.size)  # noqa: E731
    grow = PlugHistory(block=10.0).compute(windows(phi, vx(0.1), t_end=100.0), 0.0, t_from=20.0)
    assert len(grow.rows) == 10
    assert grow.growth_rate == pytest.approx(0.1, abs=0.02)
    assert grow.growth_rate > 3 * grow.growth_rate_err
    assert grow.rows[-1]["plug_thickness_velocity"] > grow.rows[0]["plug_thickness_velocity"] + 6
    flat = PlugHistory(block=10.0).compute(windows(phi, vx(0.0), t_end=100.0), 0.0, t_from=20.0)
    assert abs(flat.growth_rate) <= 3 * flat.growth_rate_err + 1e-9
    assert flat.fit_window == (20.0, 100.0)


def test_plug_growth_rate_err_holds_95_percent_of_flat_plugs_within_two_errors():
    # A plug that does not grow, its place wandering between blocks: over the 6 blocks of a
    # window the slope's bare standard error (4 dof) holds only ~88 % within 2 errors.
    H = 40.0
    laws = {round(w, 2): integrate_law(2.0, 3.0, H, w, dz=0.25) for w in np.arange(3, 9.01, 0.1)}
    rng = np.random.default_rng(7)
    inside = bare = 0
    runs = 100
    for _ in range(runs):
        w_block = np.round(np.clip(6.0 + rng.normal(0, 0.6, 6), 3, 9), 1)

        def vx(zz, t, w_block=w_block):
            return np.interp(zz, *laws[w_block[min(int(t // 10), 5)]])

        h = PlugHistory(block=10.0).compute(windows(lambda zz, t, k: bed(zz, H), vx, t_end=60.0),
                                            0.0)  # fmt: skip
        inside += abs(h.growth_rate) < 2 * h.growth_rate_err
        bare += abs(h.growth_rate) < 2 * h.growth_rate_err / 1.4347
    assert inside >= 0.93 * runs and bare < inside  # 98 and 91 here


def test_an_analysis_refuses_its_results_before_compute_and_fits_carry_errors():
    from chuteflow.results import NotComputed

    plug = PlugFinder()
    with pytest.raises(NotComputed, match="PlugFinder.plug_thickness: call compute"):
        plug.plug_thickness  # noqa: B018
    with pytest.raises(NotComputed, match="StressFit.kappa"):
        StressFit().kappa  # noqa: B018
    H = 40.0
    z, v = integrate_law(1.5, 4.0, H, 0.0)
    mod = ModifiedBagnoldFit().compute(Profile(z=z, phi=bed(z, H), vx=v), THETA, 0.0, H)
    assert mod.kappa.err > 0 and mod.beta.known
    assert set(mod.to_dict()) >= {"kappa", "kappa_err", "beta", "beta_err", "linear_layer_err"}


def test_every_summary_key_is_in_the_results_schema(tmp_path):
    from chuteflow.analyze import analyze_profile
    from chuteflow.results import KEYS, SCHEMA, TABLE_KEYS, leaves

    H, w = 40.0, 10.0
    z, v = integrate_law(2.0, 3.0, H, w, dz=0.5)
    zz = np.arange(0.25, 46, 0.5)
    tau = np.interp(zz, z, C * (H - z), right=0)
    cols = {"z": zz, "phi": bed(zz, H), "vx": np.interp(zz, z, v), "tau": tau,
            "szz": tau / math.tan(math.radians(THETA))}  # fmt: skip
    csv = tmp_path / "p.csv"
    csv.write_text(",".join(cols) + "\n" + "\n".join(
        ",".join(f"{c[i]:.8g}" for c in cols.values()) for i in range(zz.size)) + "\n")
    s = analyze_profile(csv, THETA, 0.1, 0.01, tmp_path / "out")
    got = leaves(s)
    assert len(got) > 60 and all(k in KEYS for k in got), [k for k in got if k not in KEYS]
    assert set(s["units"]) <= set(KEYS) and s["units"]["plug_thickness"] == "d"
    assert set(TABLE_KEYS) <= set(KEYS) and len({k.name for k in SCHEMA}) == len(SCHEMA)
    # A summary with a key outside the schema is refused before it is written.
    from chuteflow.analyze import check_schema

    with pytest.raises(KeyError, match="bogus"):
        check_schema({**s, "bogus": 1.0})


def test_eq11_gives_101_d_for_A_06_at_22_deg():
    assert plug_eq11(0.6, 0.01, 22.0) == pytest.approx(101.2, abs=0.2)


def test_regime_rule_classifies_stopping_steady_and_accelerating_runs():
    t = np.linspace(0, 100, 101)
    rng = np.random.default_rng(1)
    stopping = 0.5 * np.exp(-t / 5.0)
    steady = 2.0 * (1 - np.exp(-t / 10.0)) + rng.normal(0, 0.01, t.size)
    accelerating = 0.05 * t + rng.normal(0, 0.01, t.size)
    slowing = 3.0 - 0.02 * t  # still moving, but decelerating
    assert Regime.compute(t, stopping).regime == "no_flow"
    assert Regime.compute(t, steady).regime == "steady"
    assert Regime.compute(t, accelerating).regime == "unstable"
    assert Regime.compute(t, slowing).regime == "no_flow"


def test_end_of_run_rule_reads_a_window_that_wanders_against_the_whole_flow():
    # A small bed's KE holds its level but wanders (8 %, correlated over 20 tau): the last
    # 50 tau's line often falls or rises by more than tol. The window's rule then calls a
    # steady flow no_flow or unstable; the end-of-run rule reads the whole flow.
    win, wrong = (550.0, 600.0), 0
    for seed in range(16):
        t, e, _ = ke_series(lambda t: 1.5 * (1 - np.exp(-t / 40.0)), t_end=600.0, noise=0.08,
                            corr=20.0, seed=seed)  # fmt: skip
        sel = t >= win[0]
        wrong += Regime.compute(t[sel], e[sel], window_frac=1.0).regime != "steady"
        reg = Regime.at_end(t, e, win)
        assert reg.regime == "steady", (seed, reg.reason())
        if abs(reg.relative_change) > reg.tol:
            assert reg.basis == "approach" and "over the whole flow" in reg.reason()
        else:
            assert reg.basis == "trend" and reg.approach is not None
    assert wrong >= 6, wrong  # 9 of these 16
    # It is no more lenient with flows that stop or run away, whatever their window says.
    cases = {"no_flow": [lambda t: 3.0 * np.exp(-t / 150.0) + 0 * t,  # decays to rest
                         lambda t: 6.0 - 0.006 * t],  # slows down at a steady rate
             "unstable": [lambda t: 0.5 * t + 0.002 * t**2],
             "steady": [lambda t: 5.0 + 5.0 * np.exp(-t / 150.0)]}  # slows down to its state
    for want, kes in cases.items():
        for ke in kes:
            for seed in range(4):
                t, e, _ = ke_series(ke, t_end=600.0, noise=0.03, corr=5.0, seed=seed)
                reg = Regime.at_end(t, e, win)
                assert reg.regime == want, (want, seed, reg.reason())
    # The decay extrapolates to a KE that cannot be told from zero; the steady rate of
    # slowing shows no levelling-off, and its straight line over the flow decides.
    t, e, _ = ke_series(cases["no_flow"][0], t_end=600.0, noise=0.03, corr=5.0)
    assert "extrapolates to arrest" in Regime.at_end(t, e, win).reason()
    t, e, _ = ke_series(cases["no_flow"][1], t_end=600.0, noise=0.03, corr=5.0)
    reg = Regime.at_end(t, e, win)
    assert reg.horizon is not None and reg.horizon[1] < -0.2 and "beyond tol" in reg.reason()
    # A KE that grows at a steady rate and wanders as much: never no_flow (its approach fit
    # may extrapolate to a KE it cannot determine, which is not an arrest), mostly unstable.
    got = [Regime.at_end(*ke_series(lambda t: 1 + 0.004 * t, t_end=600.0, noise=0.08,
                                    corr=20.0, seed=seed)[:2], win).regime
           for seed in range(12)]  # fmt: skip
    assert "no_flow" not in got and got.count("unstable") >= 7, got
    # A creep under tol per window that adds 40 % over the flow: the window's line calls most
    # of these steady; the line over the flow, beyond tol at 2 sigma, says unstable where the
    # approach fit sees no level.
    window_says, says = [], []
    for seed in range(12):
        t, e, _ = ke_series(lambda t: 2 + 0.003 * t, t_end=600.0, noise=0.03, corr=5.0,
                            seed=seed)  # fmt: skip
        window_says.append(Regime.compute(t[t >= win[0]], e[t >= win[0]], 1.0).regime)
        says.append(Regime.at_end(t, e, win).regime)
    assert window_says.count("unstable") <= 3 and says.count("unstable") >= 5, says
    assert "no_flow" not in says
    # At rest: arrested, no fit needed.
    rest = Regime.at_end(t, 1e-6 * np.exp(-t), win)
    assert rest.regime == "no_flow" and rest.basis == "arrest" and rest.approach is None
    assert Regime.at_end(t, e, (599.95, 600.0)).window[0] == pytest.approx(599.8)


@pytest.mark.parametrize("T", [60.0, 120.0])
def test_approach_fit_extrapolates_an_exponential_approach_to_its_steady_value(T):
    win = (200.0, 250.0)
    for seed in range(10):  # the errors must hold for every realisation of the noise
        t, e, true = ke_series(lambda t: 10.0 * (1 - np.exp(-t / T)), seed=seed)
        fit = ApproachFit().compute(t, e, win)
        gap = 1 - true[t >= win[0]].mean() / 10.0  # 0.024 (T = 60), 0.154 (T = 120)
        assert fit.state in (("levelled", "approaching") if T == 60.0 else ("approaching",))
        assert abs(fit.gap.value - gap) < 2 * fit.gap.err, (seed, fit.gap, gap)
        assert fit.gap.err < (0.05 if T == 60.0 else 0.16)
        assert abs(fit.relaxation_time.value - T) < 2 * fit.relaxation_time.err + 0.1 * T
        assert abs(fit.ke_inf.value - 10.0) < 2 * fit.ke_inf.err + 0.2
        # The trend rule calls the slower one steady over its last 50 tau (4 % change): the
        # fit sees it about 15 % short of its steady value.
        if T == 120.0 and seed == 3:
            assert Regime.compute(t[t >= 200], e[t >= 200], window_frac=1.0).regime == "steady"
            assert fit.gap.value > 0.1


def test_approach_fit_errors_hold_for_a_ke_that_wanders_slowly():
    # Noise correlated over 15 tau, as a small bed's KE wanders: the residuals of 5 tau blocks
    # are correlated, and the errors must grow with them (the AR(1) factor) to keep holding.
    held = 0
    for T in (60.0, 120.0):
        for seed in range(20):
            t, e, true = ke_series(lambda t, T=T: 10.0 * (1 - np.exp(-t / T)), seed=seed,
                                   corr=15.0, noise=0.03)  # fmt: skip
            fit = ApproachFit().compute(t, e, (200.0, 250.0))
            gap = 1 - true[t >= 200.0].mean() / 10.0
            held += abs(fit.gap.value - gap) < 2 * fit.gap.err
    assert held >= 38, held  # 36 of 40 without the factor


def test_one_span_that_extrapolates_wildly_does_not_make_the_gap_s_error():
    # The quick job's seed 3: its longest span reaches into the mobilisation and fits T of
    # thousands of tau, a gap of +0.79 +- 3.5. Half the spans' range made the gap's error
    # 0.40 with it; without that span the spread is the others' (0.004-0.108).
    data = np.genfromtxt(Path(__file__).parent / "data" / "quick_seed3_flow_ke.csv",
                         delimiter=",", names=True, skip_header=2)  # fmt: skip
    fit = ApproachFit().compute(data["time"], data["ke_per_grain"], (199.5, 259.6))
    seen = [s for s in fit.per_span if s["seen"]]
    errs = np.array([s["gap_err"] for s in seen])
    wild = [s for s in seen if s["gap_err"] > 3 * np.median(errs)]
    assert len(wild) == 1 and wild[0]["gap"] > 0.5 and wild[0]["T"] > 1000
    rest = [s["gap"] for s in seen if s is not wild[0]]
    stat = float(np.median(errs))
    assert fit.gap.value == pytest.approx(np.median([s["gap"] for s in seen]))
    assert fit.gap.err == pytest.approx(math.hypot(stat, 0.5 * (max(rest) - min(rest))))
    assert 0.05 < fit.gap.err < 0.15
    # The state still reads every span: not levelled while one of them says 79 % short.
    assert fit.state == "approaching" and fit.gap_range[1] > 0.7


def test_normal_inverse_keeps_the_small_directions_of_an_ill_scaled_design():
    # A span 30 relaxation times long: the exponential's column grows to e^30, and the
    # pseudo-inverse of X'X unscaled drops the constant's direction as round-off (an error
    # of 0). With the columns scaled it is what the QR factorisation X = QR gives,
    # R^-1 R^-T, which never forms X'X.
    n = 40
    X = np.column_stack([np.ones(n), np.exp(np.linspace(30.0, 0.0, n))])
    assert np.linalg.pinv(X.T @ X)[0, 0] < 1e-20
    r_inv = np.linalg.inv(np.linalg.qr(X)[1])
    want = r_inv @ r_inv.T
    assert want[0, 0] > 1.0 / n
    assert normal_inverse(X)[0, 0] == pytest.approx(want[0, 0], rel=1e-6)
    well = np.column_stack([np.ones(n), np.linspace(0.0, 1.0, n)])
    assert np.allclose(normal_inverse(well), np.linalg.inv(well.T @ well))


def test_the_window_mean_ke_error_holds_for_a_ke_correlated_over_a_quarter_window():
    # AR(1) noise of 5 % with a 15 tau correlation time, a 60 tau window of 12 blocks: the
    # blocks' scatter and lag-1 correlation from the window alone are biased low, so the
    # mean's error from them holds the true mean too rarely; with both from the approach's
    # longest span, 68 % (measured: 59 % and 67 % of the 61 that levelled).
    own = fit = n = 0
    for seed in range(80):
        t, e, true = ke_series(lambda t: 5.0 * (1 - np.exp(-t / 20.0)), t_end=300.0,
                               noise=0.05, corr=15.0, seed=seed)  # fmt: skip
        win = t >= 240.0
        reg = Regime.compute(t[win], e[win], window_frac=1.0)
        appr = ApproachFit().compute(t, e, (240.0, 300.0))
        if appr.state not in ("levelled", "approaching"):  # no fitted level to measure about
            assert math.isnan(appr.window_ke_err)
            continue
        miss = abs(reg.ke_per_grain - true[win].mean())
        n += 1
        own += miss < reg.ke_per_grain_err
        fit += miss < appr.window_ke_err
    assert n >= 50 and own <= 0.62 * n and 0.6 * n <= fit <= 0.8 * n, (n, own, fit)
    assert reg.to_dict()["ke_per_grain_err"] == reg.ke_per_grain_err
    # The analysis quotes the largest of the window's own, the fit's and the wander's.
    from chuteflow.analyze import _widen_ke_error

    rule = reg.to_dict()
    _widen_ke_error(rule, appr)
    assert rule["ke_per_grain_err"] == max(reg.ke_per_grain_err, appr.window_ke_err)
    appr.wander = 1.0  # a flow whose window-length means wander by 100 %
    _widen_ke_error(rule, appr)
    assert rule["ke_per_grain_err"] == pytest.approx(reg.ke_per_grain)


def test_integrated_time_of_a_correlated_ke_is_what_makes_its_means_scatter():
    # AR(1) noise sampled every 0.1 tau with correlation time tc: T_int = 0.1 (1 + a) / (1 - a)
    # with a = exp(-0.1 / tc), about 2 tc; white noise: one sample, 0.1 tau.
    for tc, seeds, t_end in ((0.01, 2, 600.0), (2.0, 4, 600.0), (15.0, 16, 1000.0)):
        a = math.exp(-0.1 / tc)
        series = [ke_series(lambda t: np.full(t.size, 3.0), t_end=t_end, noise=0.05, corr=tc,
                            seed=s)[1] for s in range(seeds)]  # fmt: skip
        got, lag = integrated_time(series, 0.1)
        assert got == pytest.approx(0.1 * (1 + a) / (1 - a), rel=0.15), (tc, got)
        rho = autocorrelation(series)
        assert rho[0] == pytest.approx(1.0) and rho[1] == pytest.approx(a, abs=0.05)
        assert 0 < lag * 0.1 < 4 * got  # Sokal's window, 5 T_int / 2 before the correction
        # each series about its own mean: a level that differs between them is not correlation
        shifted = [x + 0.5 * k for k, x in enumerate(series)]
        assert integrated_time(shifted, 0.1)[0] == pytest.approx(got)
    # the mean of T tau then scatters by sd sqrt(T_int / T) (40 series of 300 tau, tc = 15;
    # without the correction for each series' own mean, it came to 0.69 of the scatter)
    runs = [ke_series(lambda t: np.full(t.size, 3.0), t_end=300.0, noise=0.05, corr=15.0,
                      seed=100 + s)[1] for s in range(40)]  # fmt: skip
    t_int, _ = integrated_time(runs, 0.1)
    sd = float(np.mean([np.std(x, ddof=1) for x in runs]))
    seen = float(np.std([x.mean() for x in runs], ddof=1))
    assert 0.75 * sd * math.sqrt(t_int / 300.0) < seen < 1.33 * sd * math.sqrt(t_int / 300.0)
    t_raw, _ = integrated_time(runs, 0.1, corrected=False)
    assert t_raw < t_int and sd * math.sqrt(t_raw / 300.0) < 0.8 * seen
    with pytest.raises(ValueError, match="4 or more"):
        integrated_time([np.ones(3)], 0.1)


def test_approach_fit_measures_how_far_window_means_wander_about_the_approach():
    # AR(1) noise of 5 % and correlation time tc: a 50 tau window's mean scatters by
    # 5 % sqrt((2 tc / W)(1 - (tc / W)(1 - exp(-W / tc)))), 1.4 % at tc = 2, 3.9 % at 30.
    W, med = 50.0, {}
    for tc in (2.0, 30.0):
        want = 0.05 * math.sqrt(2 * tc / W * (1 - tc / W * (1 - math.exp(-W / tc))))
        got = []
        for seed in range(24):
            t, e, _ = ke_series(lambda t: 10.0 * (1 - np.exp(-t / 60.0)), t_end=600.0,
                                noise=0.05, corr=tc, seed=seed)  # fmt: skip
            fit = ApproachFit().compute(t, e, (600.0 - W, 600.0))
            if fit.state in ("levelled", "approaching"):
                assert fit.wander_stretches == 8  # the 0.7 span: 420 tau
                got.append(fit.wander)
        assert len(got) >= 15
        med[tc] = float(np.median(got))
        rms = float(np.sqrt(np.mean(np.square(got))))
        assert 0.8 * want < rms < 1.25 * want, (tc, rms, want)  # 1.05 and 0.90 here
    assert med[30.0] > 2 * med[2.0]
    # Fewer than 4 window-length stretches: not measured.
    t, e, _ = ke_series(lambda t: 10.0 * (1 - np.exp(-t / 30.0)))
    short = ApproachFit().compute(t, e, (150.0, 250.0))
    assert short.state == "levelled" and short.wander_stretches == 1
    assert math.isnan(short.wander) and math.isnan(short.to_dict()["wander"])


def test_approach_fit_sees_a_levelled_flow_a_runaway_and_a_flow_slowing_to_its_state():
    win = (250.0, 300.0)
    t, e, _ = ke_series(lambda t: 5.0 * (1 - np.exp(-t / 20.0)), t_end=300.0)
    flat = ApproachFit().compute(t, e, win)
    assert flat.state == "levelled" and abs(flat.gap.value) < 0.01
    assert -0.05 <= flat.gap_range[0] and flat.gap_range[1] <= 0.05
    # A KE flat from the start: levelled, whatever the noise (a span with no curvature whose
    # straight line is flat counts as at its mean).
    states = [ApproachFit().compute(*ke_series(lambda t: 5.0 + 0 * t, t_end=300.0,
                                               seed=seed)[:2], win).state for seed in range(12)]
    assert "no_approach" not in states and states.count("levelled") >= 9, states
    t, e, _ = ke_series(lambda t: 0.5 * t + 0.002 * t**2, t_end=300.0)
    run = ApproachFit().compute(t, e, win)
    assert run.state == "no_approach" and math.isnan(run.gap.value)
    t, e, true = ke_series(lambda t: 5.0 + 5.0 * np.exp(-t / 100.0), t_end=300.0)
    slow = ApproachFit().compute(t, e, win)
    gap = 1 - true[t >= win[0]].mean() / 5.0  # -0.065: above its steady value
    assert slow.state == "approaching" and slow.gap.value < -0.03
    assert abs(slow.gap.value - gap) < 2 * slow.gap.err
    short = ApproachFit().compute(t[t < 30], e[t < 30])
    assert short.state == "too_short" and math.isnan(short.gap.value)
    with pytest.raises(ValueError, match="block = 0.0 tau"):
        ApproachFit(block=0.0).compute(t, e)


def test_analyze_profile_from_elsewhere_writes_summary_and_figures(tmp_path):
    H, w = 40.0, 12.0
    z = np.arange(0.5, 46, 1.0)
    zl, vl = integrate_law(2.0, 3.0, H, w, dz=1.0)
    csv = tmp_path / "prof.csv"
    np.savetxt(csv, np.column_stack([z, bed(z, H, w, 0.025), np.interp(z, zl, vl)]),
               delimiter=",", header="z,phi,vx", comments="")  # fmt: skip
    out = tmp_path / "an"
    assert cli.main(["analyze", "--profile", str(csv), "--theta", "24", "--A", "0.08",
                     "-o", str(out)]) == 0  # fmt: skip
    s = json.loads((out / "summary.json").read_text())
    for key in ("regime", "surface_height", "plug_thickness", "plug_thickness_err",
                "plug_thickness_eq11"):  # fmt: skip
        assert key in s
    assert set(s["bagnold"]) >= {"kappa", "kappa_err", "rms_residual"}
    assert set(s["modified_bagnold"]) >= {"kappa", "kappa_err", "beta", "beta_err",
                                          "rms_residual"}  # fmt: skip
    assert set(s["omega"]) == {"h/4", "h/2", "3h/4"}
    assert s["plug_thickness_eq11"] == pytest.approx(plug_eq11(0.08, 0.01, 24.0))
    assert (out / "profiles.png").stat().st_size > 1000 and (out / "fits.png").exists()


def test_analyze_profile_refuses_missing_columns(tmp_path, capsys):
    csv = tmp_path / "p.csv"
    csv.write_text("z,vx\n1,0\n2,1\n")
    assert cli.main(["analyze", "--profile", str(csv), "--theta", "24", "-o", str(tmp_path)]) == 2
    assert "phi" in capsys.readouterr().err


def test_steadiness_command_fits_every_member_of_a_ke_csv_and_refuses_bad_input(tmp_path,
                                                                               capsys):
    rows = ["member,time,ke_per_grain,in_window"]
    for name, T in (("fast", 20.0), ("slow", 150.0)):
        t, e, _ = ke_series(lambda t, T=T: 4.0 * (1 - np.exp(-t / T)), t_end=300.0)
        rows += [f"{name},{a:.1f},{b:.6g},{int(a >= 250)}" for a, b in zip(t, e, strict=True)]
    src = tmp_path / "ke_panels.csv"
    src.write_text("\n".join(rows) + "\n")
    out, png = tmp_path / "steadiness.csv", tmp_path / "steadiness.png"
    assert cli.main(["steadiness", str(src), "--csv", str(out), "--plot", str(png)]) == 0
    assert png.stat().st_size > 10_000
    text = capsys.readouterr().out
    assert "fast: approach: levelled" in text and "slow: approach: approaching" in text
    import csv

    with open(out, newline="") as fh:
        fast, slow = ({k: (v if k in ("member", "state") or k.startswith("regime")
                           else float(v)) for k, v in r.items()}
                      for r in csv.DictReader(fh))  # fmt: skip
    # slow: 1 - mean over 250-300 tau of (1 - e^(-t/150)) = 0.172
    assert slow["member"] == "slow" and slow["gap"] == pytest.approx(0.172,
                                                                     abs=2 * slow["gap_err"])
    assert abs(fast["gap"]) < 0.02 and fast["window_t0"] == slow["window_t0"] == 250.0
    # Both steady by the end-of-run rule: fast by its window's line, slow (up 8 % across the
    # window, the 17 % gap still closing) by its approach levelling off.
    assert (fast["regime"], fast["regime_basis"]) == ("steady", "trend")
    assert (slow["regime"], slow["regime_basis"]) == ("steady", "approach"), slow
    assert "steady: KE change" in text and "levels off at" in text
    for bad, msg in (("time,ke\n1,2\n", "needs the columns time and ke_per_grain"),
                     ("time,ke_per_grain\n1,x\n", "line 2: not a number")):
        (tmp_path / "bad.csv").write_text(bad)
        assert cli.main(["steadiness", str(tmp_path / "bad.csv")]) == 2
        assert msg in capsys.readouterr().err
    assert cli.main(["steadiness", str(src), "--tol", "1.5"]) == 2
    err = capsys.readouterr().err
    assert "--tol 1.5" in err and "run.steady_tol: Input should be less than 1" in err
    assert cli.main(["steadiness", str(tmp_path)]) == 2  # a folder that is not a run
    assert "thermo.csv is missing" in capsys.readouterr().err


def test_jackknife_drift_sees_a_law_that_moves_within_the_window():
    # beta ramps from 3 to 5 over 60 windows (a law still moving while the KE may look flat),
    # with 1 % noise: the drift of Omega across the window is the ramp's change in Omega, to
    # 15 % (8 % here), and far beyond its error; reversed in time, it changes sign.
    H, n_win = 40.0, 60
    grid = np.round(np.arange(3.0, 5.01, 0.05), 2)
    laws = {b: integrate_law(2.0, b, H, 0.0, dz=1.0) for b in grid}
    noise = np.random.default_rng(3).normal(0, 0.01, (n_win, 46))

    def omega(p):
        mod = ModifiedBagnoldFit().compute(p, THETA, plug_thickness=0.0, surface_height=H)
        return {"omega": OmegaRatio().compute(mod).omega["h/2"].value}

    def run(betas):
        def vx(z, t):
            k = int(t)
            zl, vl = laws[betas[k]]
            return np.interp(z, zl, vl) * (1 + noise[k]) * (z < H)

        prof = windows(lambda z, t, k: bed(z, H), vx, t_end=float(n_win))
        return JackknifeErrors(blocks=6).compute(prof, -math.inf, 0.0, omega).drift["omega"]

    ramp = grid[np.round(np.linspace(0, grid.size - 1, n_win)).astype(int)]
    z = np.arange(0.5, 46, 1.0)
    ends = [omega(Profile(z=z, phi=bed(z, H), vx=np.interp(z, *laws[b]) * (z < H)))["omega"]
            for b in (3.0, 5.0)]  # fmt: skip
    change, err = run(ramp)
    assert change == pytest.approx(ends[1] - ends[0], rel=0.15)
    assert change > 5 * err > 0
    back, err_back = run(ramp[::-1])
    assert back == pytest.approx(ends[0] - ends[1], rel=0.15)
    assert -back > 5 * err_back > 0


def test_window_scatter_sees_a_law_that_wanders_slower_than_the_window():
    # beta holds one value per 50 tau stretch (3.0-5.0) and is constant within each: the
    # jackknife within the last window sees nothing, the scatter over the stretches is that
    # of the laws' Omega. The KE is flat, so every stretch of the approach fit's span counts.
    H, length = 40.0, 50.0
    betas = [4.0, 3.0, 5.0, 3.5, 4.5, 4.0, 3.25, 4.75]  # the last window first, going back
    laws = {b: integrate_law(2.0, b, H, 0.0, dz=1.0) for b in set(betas)}
    n_win = int(length) * len(betas)

    def omega(p):
        mod = ModifiedBagnoldFit().compute(p, THETA, plug_thickness=0.0, surface_height=H)
        return {"omega": OmegaRatio().compute(mod).omega["h/2"].value}

    def vx(z, t):
        zl, vl = laws[betas[len(betas) - 1 - int(t // length)]]
        return np.interp(z, zl, vl) * (z < H)

    prof = windows(lambda z, t, k: bed(z, H), vx, t_end=float(n_win))
    t, e, _ = ke_series(lambda t: 5.0 + 0 * t, t_end=float(n_win), seed=1)
    win = (n_win - length, float(n_win))
    appr = ApproachFit().compute(t, e, win)
    assert appr.state == "levelled"
    whole = omega(average_windows(prof, win[0], 0.0))
    ws = WindowScatter().compute(prof, appr, 0.0, omega, whole)
    # The longest span fitted is the last 70 % of the flow: 5 whole stretches of 50 tau.
    assert len(ws.stretches) == 5 and ws.stretches[1] == (n_win - 2 * length, n_win - length)
    z = np.arange(0.5, 46, 1.0)
    want = [omega(Profile(z=z, phi=bed(z, H), vx=np.interp(z, *laws[b]) * (z < H)))["omega"]
            for b in betas[:5]]  # fmt: skip
    assert ws.values["omega"] == pytest.approx(want, rel=1e-6)
    assert ws.sd["omega"] == pytest.approx(np.std(want, ddof=1), rel=1e-6)
    assert JackknifeErrors(blocks=6).compute(prof, win[0], 0.0, omega).errors["omega"] < (
        0.01 * ws.sd["omega"])
    # A flow still approaching: only the stretches whose KE lies within tol of the window's.
    t, e, _ = ke_series(lambda t: 5.0 * (1 - 0.4 * np.exp(-t / 150.0)), t_end=float(n_win),
                        noise=0.002, seed=1)  # fmt: skip
    slow = ApproachFit().compute(t, e, win)
    near = WindowScatter().compute(prof, slow, 0.0, omega, whole)
    c = slow.longest_curve(np.array([win[0], win[1]])).mean()
    for a, b in near.stretches:
        assert abs(slow.longest_curve(np.linspace(a, b, 21)).mean() / c - 1) < 0.05 + 0.01
    assert 1 < len(near.stretches) < 5
    few = WindowScatter(min_stretches=len(near.stretches) + 1).compute(prof, slow, 0.0, omega,
                                                                       whole)  # fmt: skip
    assert math.isnan(few.sd["omega"])
    with pytest.raises(ValueError, match="min_stretches = 1 "):
        WindowScatter(min_stretches=1).compute(prof, slow, 0.0, omega, whole)


def test_assign_sets_what_lookup_reads_at_any_depth():
    # The jackknife writes its errors back with assign: the stress fit's Omega errors sit two
    # levels down, under a key with a "/" in it.
    s = {"omega_err": {"h/2": 1.0}, "plug_thickness_err": 2.0,
         "stress_fit": {"kappa_err": 3.0, "omega_err": {"h/2": 4.0}}}  # fmt: skip
    for i, key in enumerate(("omega_err.h/2", "plug_thickness_err", "stress_fit.kappa_err",
                             "stress_fit.omega_err.h/2")):  # fmt: skip
        assign(s, key, 10.0 + i)
        assert lookup(s, key) == 10.0 + i
    assert s["stress_fit"]["omega_err"] == {"h/2": 13.0} and len(s["stress_fit"]) == 2
    with pytest.raises(KeyError, match="not in this summary"):
        assign({"omega_err": {}}, "omega_err.h/2", 1.0)
    with pytest.raises(KeyError, match="not a key of the results schema"):
        assign(s, "stress_fit.nonsense", 1.0)


def test_jackknife_errors_see_a_profile_whose_shape_wanders_and_the_fit_does_not():
    # beta wanders (AR(1), 30 %, correlated over 3 windows), so the 60 windows hold ~10
    # independent shapes; the fit's covariance takes all 60 as independent. (A wander slower
    # than a block, 15 windows, the jackknife sees only in part: a third of the scatter.)
    H, n_win = 40.0, 60
    grid = np.round(np.arange(1.0, 8.01, 0.25), 2)
    laws = {b: integrate_law(2.0, b, H, 0.0, dz=1.0) for b in grid}
    rho = math.exp(-1.0 / 3.0)

    def omega(p):
        mod = ModifiedBagnoldFit().compute(p, THETA, plug_thickness=0.0, surface_height=H)
        o = OmegaRatio().compute(mod).omega["h/2"]
        return {"omega": o.value, "fit_err": o.err}

    full, fit_err, jk_err = [], [], []
    for seed in range(16):
        rng = np.random.default_rng(seed)
        a = np.zeros(n_win)
        a[0] = rng.normal()
        for k in range(1, n_win):
            a[k] = rho * a[k - 1] + math.sqrt(1 - rho * rho) * rng.normal()
        betas = grid[np.abs(grid[None, :] - (4.0 * (1 + 0.3 * a))[:, None]).argmin(axis=1)]
        noise = rng.normal(0, 0.01, (n_win, 46))

        def vx(z, t, betas=betas, noise=noise):
            k = int(t)
            zl, vl = laws[betas[k]]
            return np.interp(z, zl, vl) * (1 + noise[k]) * (z < H)

        prof = windows(lambda z, t, k: bed(z, H), vx, t_end=float(n_win))
        m = omega(average_windows(prof, -math.inf, 0.0))
        jk = JackknifeErrors(blocks=6).compute(prof, -math.inf, 0.0, omega)
        assert jk.block_time == pytest.approx(10.0)
        full.append(m["omega"])
        fit_err.append(m["fit_err"])
        jk_err.append(jk.errors["omega"])
    full, fit_err, jk_err = map(np.array, (full, fit_err, jk_err))
    scatter = full.std(ddof=1)
    assert scatter > 5 * np.median(fit_err)  # the fit's error misses the wander
    assert 0.5 < np.median(jk_err) / scatter < 1.6  # the jackknife's sees it (0.74 here)
    assert np.sum(np.abs(full - full.mean()) < 2 * jk_err) >= 11  # 12 of 16 here
    # A wander with no trend shows no drift across the window beyond its errors.
    assert abs(jk.drift["omega"][0]) < 3 * jk.drift["omega"][1]
    with pytest.raises(ValueError, match="blocks = 1"):
        JackknifeErrors(blocks=1).compute(prof, -math.inf, 0.0, omega)
    assert JackknifeErrors(blocks=40).compute(prof, -math.inf, 0.0, omega).errors == {}
    # In the summary: each error the larger of the fit's and the jackknife's, both kept.
    from chuteflow.analyze import check_schema, jackknife_errors, summarize

    s, _ = summarize(average_windows(prof, -math.inf, 0.0), THETA, 0.0, 0.01)
    s["jackknife"] = jackknife_errors(s, prof, -math.inf, math.inf, 0.0, THETA, 0.0, 0.01)
    check_schema(s)
    jk = s["jackknife"]
    assert jk["blocks"] == 6 and {"omega_err.h/2", "plug_thickness_err"} <= set(jk["err"])
    for key, e in jk["err"].items():
        assert lookup(s, key) == max(e, jk["fit_err"][key]), key
    assert s["omega_err"]["h/2"] == jk["err"]["omega_err.h/2"] > jk["fit_err"]["omega_err.h/2"]


def _censored_contacts(rng, n, tau, span, shared=1):
    # Contacts that begin uniformly in a sampled span and live exp(tau); those still open at
    # its end are censored there. ``shared``: contacts in groups with one lifetime (correlated).
    groups = -(-n // shared)
    start = np.repeat(rng.uniform(0.0, span, groups), shared)[:n]
    life = np.repeat(rng.exponential(tau, groups), shared)[:n]
    still_open = start + life > span
    return np.where(still_open, span - start, life), still_open, start


def test_contact_survival_undoes_the_censoring_that_biases_the_closed_fraction():
    from chuteflow.analysis import ContactSurvival

    rng = np.random.default_rng(3)
    truth = math.exp(-0.3 / 1.5)
    ok, medians, median_errs = [], [], []
    for _ in range(20):
        d, op, st = _censored_contacts(rng, 8000, 1.5, 10.0)
        cs = ContactSurvival().compute(d, op, st)
        ok.append(abs(cs.probe_value - truth) < 2 * cs.probe_err)
        medians.append(cs.median)
        median_errs.append(cs.median_err)
        # The histogram's closed contacts: long ones outlast the window, so too few long.
        assert cs.closed_fraction < truth - 3 * cs.probe_err
        assert cs.n_open > 0.1 * d.size
    assert sum(ok) >= 16  # ~95 % within 2 sigma
    assert cs.median == pytest.approx(1.5 * math.log(2), rel=0.1)
    # The median's jackknife error is the scatter of the medians between samples.
    assert np.mean(median_errs) == pytest.approx(np.std(medians, ddof=1), rel=0.5)
    # Durations on a sampling grid (0.1 tau) coarser than the median's scatter: the blocks
    # agree on the median to the grid point (S = 0.55 at 0.3, 0.45 at 0.4), which is all that
    # is known, half a step either way.
    d, op, st = _censored_contacts(rng, 20000, 0.5, 10.0)
    grid = ContactSurvival().compute(np.ceil(d / 0.1) * 0.1, op, st)
    assert grid.median == pytest.approx(0.4) and grid.median_err == pytest.approx(0.05)
    # Independent contacts: the jackknife and Greenwood agree. Contacts in groups of 40 that
    # share their lifetime: Greenwood counts each as news, the jackknife over start time sees
    # the groups (about sqrt(40) larger).
    assert cs.probe_err_jackknife == pytest.approx(cs.probe_err_greenwood, rel=0.6)
    d, op, st = _censored_contacts(rng, 4000, 1.5, 10.0, shared=40)
    cs = ContactSurvival(blocks=10).compute(d, op, st)
    assert cs.probe_err_jackknife > 3 * cs.probe_err_greenwood
    assert cs.probe_err == cs.probe_err_jackknife and "jackknife" in cs.error_from
    # Without start times: Greenwood's alone, and said so.
    cs = ContactSurvival().compute(d, op)
    assert cs.probe_err == cs.probe_err_greenwood and "Greenwood" in cs.error_from
    # Exact on a small sample: S drops by 1/at-risk at each ending, not at a censoring.
    cs = ContactSurvival().compute(np.array([0.1, 0.2, 0.4, 0.5]),
                                   np.array([False, True, False, True]))  # fmt: skip
    assert cs.survival == pytest.approx([0.75, 0.75, 0.375, 0.375])
    assert cs.probe_value == 0.75 and cs.median == 0.4
    assert cs.probe_err_greenwood == pytest.approx(0.75 * math.sqrt(1 / 12))
    with pytest.raises(ValueError, match="probe"):
        ContactSurvival(probe=0.0).compute(d, op)


def test_survival_by_height_finds_the_strain_a_contact_lasts_and_the_plug():
    from chuteflow.analysis import Profile, SurvivalByHeight

    # A flowing layer 0-14 d under a plug 14-20 d: v_x grows as Bagnold's, the plug rides
    # on it. Contacts in each 2 d bin live exp() lives whose median is 0.4 / |dv_x/dz| there
    # (the bin's mean, as the analysis takes it); the plug's outlast the 10 tau sampled.
    z = np.arange(0.5, 24.0, 1.0)
    h = 14.0
    v = 3.0 * (1.0 - (1.0 - np.minimum(z, h) / h) ** 1.5)
    phi = np.where(z < 20.0, 0.58, 0.0)
    p = Profile(z=z, phi=phi, vx=v)
    g = np.abs(p.shear_rate())
    rng = np.random.default_rng(5)
    parts = []
    for lo in np.arange(0.0, 20.0, 2.0):
        rate = g[(z >= lo) & (z < lo + 2.0)].mean()
        tau = 0.4 / rate / math.log(2) if lo + 2.0 <= h else 1e4
        d, op, st = _censored_contacts(rng, 3000, tau, 10.0)
        parts.append((d, op, st, rng.uniform(lo, lo + 2.0, d.size)))
    d, op, st, zc = (np.concatenate(a) for a in zip(*parts, strict=True))
    sbh = SurvivalByHeight().compute(d, op, zc, st, p, plug_thickness=20.0 - h)
    assert sbh.plug_edge == pytest.approx(h, abs=0.3)  # free_surface: phi's half at 20 d
    assert sbh.z.size == 10 and np.all(sbh.n == 3000)
    flow = sbh.z < h
    assert sbh.strain[flow] == pytest.approx(0.4, rel=0.1)
    assert sbh.strain_flowing.value == pytest.approx(0.4, abs=3 * sbh.strain_flowing.err)
    assert sbh.strain_spread < 0.1
    assert np.all(np.isnan(sbh.median[~flow]))  # the plug's contacts outlast the sampling
    assert sbh.plug.probe_value > 0.99 > sbh.flowing.probe_value + 10 * sbh.flowing.probe_err
    assert np.all(np.isfinite(sbh.median_err[flow])) and np.all(sbh.survival_err[flow] > 0)
    out = sbh.to_dict()
    assert out["plug"]["n"] == 3 * 3000 and out["strain_flowing"] == sbh.strain_flowing.value
    # Without a profile: no strain and no plug, every contact in the one "flowing" whole.
    bare = SurvivalByHeight().compute(d, op, zc, st)
    assert bare.plug is None and np.isnan(bare.strain_flowing.value)
    assert "plug" not in bare.to_dict() and bare.to_dict()["flowing"]["n"] == d.size
    with pytest.raises(ValueError, match="dz"):
        SurvivalByHeight(dz=0.0).compute(d, op, zc)


def _normals_at(rng, angle_deg, spread_deg, size):
    # Unit normals pointing up, in-plane angles about angle_deg, a little out of the x-z plane.
    a = np.radians(rng.normal(angle_deg, spread_deg, size))
    tilt = rng.normal(0.0, 0.2, size)
    n = np.stack([np.cos(a), tilt, np.sin(a)], axis=1)
    n /= np.linalg.norm(n, axis=1)[:, None]
    return n * np.where(n[:, 2] < 0, -1.0, 1.0)[:, None]


def test_contact_orientation_finds_the_axes_contacts_form_and_break_along():
    from chuteflow.analysis import ContactOrientation, Profile

    # A linear shear v_x = 0.2 z under a plug above 14 d. Contacts are born about 130 deg
    # and die about 60 deg (short ones) or 80 deg (long ones); the plug's, at 90 deg, are left
    # out of the layer.
    z = np.arange(0.5, 24.0, 1.0)
    v = 0.2 * np.minimum(z, 14.0)
    p = Profile(z=z, phi=np.where(z < 20.0, 0.58, 0.0), vx=v)
    rng = np.random.default_rng(3)
    m = 6000
    d = rng.exponential(1.0, m)
    short = d < math.log(2)
    n0 = _normals_at(rng, 130.0, 15.0, m)
    n1 = np.where(short[:, None], _normals_at(rng, 60.0, 15.0, m), _normals_at(rng, 80.0, 15.0, m))
    zc = rng.uniform(0.0, 12.0, m)
    plug = _normals_at(rng, 90.0, 5.0, 500)
    args = (np.concatenate([d, np.full(500, 20.0)]), np.concatenate([np.zeros(m, bool),
            np.ones(500, bool)]), np.concatenate([zc, rng.uniform(15.0, 19.0, 500)]),
            np.concatenate([n0, plug]), np.concatenate([n1, plug]),
            rng.uniform(0.0, 10.0, m + 500))  # fmt: skip
    co = ContactOrientation().compute(*args, profile=p, plug_thickness=6.0)
    assert co.n_births == m and co.n_deaths == m  # the plug's contacts are out of the layer
    assert co.median == pytest.approx(math.log(2), rel=0.05)
    for k, want in (("births", 130.0), ("short_deaths", 60.0), ("long_deaths", 80.0),
                    ("long_births", 130.0)):  # fmt: skip
        angle, aniso, count = co.axes[k]
        assert angle.value == pytest.approx(want, abs=max(1.5, 4 * angle.err)), k
        # Angles spread by s about the axis: an anisotropy exp(-2 s^2), 0.872 for 15 deg.
        assert aniso.value == pytest.approx(math.exp(-2 * math.radians(15.0) ** 2), abs=0.02)
        assert 0.0 < angle.err < 1.5 and 0.0 < aniso.err < 0.01
    assert co.axes["short_deaths"][2] + co.axes["long_deaths"][2] == m
    assert co.shear_rate == pytest.approx(0.2, rel=0.02)
    # 130 -> 60/80 deg: a turning with the shear (negative), smaller than the affine turning
    # of a strain 0.2 x duration from 130 deg (about -0.1 rad per unit strain there).
    assert co.turning == pytest.approx(-58.0, abs=3.0)
    assert co.turning_affine < 0 and co.turning_ratio.value > 1.0
    assert co.density["births"].sum() * 10.0 == pytest.approx(1.0)
    assert np.argmax(co.density["births"]) in (12, 13) and len(co.rows()) == 18  # 120-140
    out = co.to_dict()
    assert out["births.axis"] == co.axes["births"][0].value and "turning_ratio_err" in out

    # Deaths that are exactly the affine turn of the births: a ratio of 1.
    gamma = 0.2 * d
    bx, bz = n0[:, 0] + gamma * n0[:, 2], n0[:, 2]
    affine = np.stack([bx, n0[:, 1], bz], axis=1)
    affine /= np.linalg.norm(affine, axis=1)[:, None]
    co = ContactOrientation().compute(d, np.zeros(m, bool), zc, n0, affine, None, p, 6.0)
    assert co.turning_ratio.value == pytest.approx(1.0, abs=1e-9)
    assert co.turning == pytest.approx(co.turning_affine)
    # Without a profile: the axes, no turning.
    bare = ContactOrientation().compute(d, np.zeros(m, bool), zc, n0, n1)
    assert bare.axes["births"][0].value == pytest.approx(130.0, abs=1.5)
    assert math.isnan(bare.turning_ratio.value) and math.isnan(bare.shear_rate)
    # Normals unknown (a run before they were kept) count nowhere; bad shapes are refused.
    nan = np.full((m, 3), np.nan)
    assert ContactOrientation().compute(d, np.zeros(m, bool), zc, nan, nan).n_births == 0
    with pytest.raises(ValueError, match="normals"):
        ContactOrientation().compute(d, np.zeros(m, bool), zc, n0[:10], n1)


def test_contact_orientation_counts_a_pair_that_touches_again_soon_as_a_recontact():
    from chuteflow.analysis import ContactOrientation

    # Pair 7 touches at 1.0 for 0.5 tau (gone at 1.5), again at 1.55 (a re-contact) for 0.2,
    # and at 3.0 (not); pair 9 at 0.05 (too early to know its past) and at 2.0 (its first
    # seen: not); pair 11 is unknown (-1).
    st = np.array([1.0, 1.55, 3.0, 0.05, 2.0, 2.5])
    d = np.array([0.5, 0.2, 1.0, 0.3, 0.9, 0.4])
    opened = np.array([False, False, True, False, False, False])
    pairs = np.array([7, 7, 7, 9, 9, -1])
    n = _normals_at(np.random.default_rng(1), 90.0, 10.0, st.size)
    co = ContactOrientation().compute(d, opened, np.ones(st.size), n, n, st, pairs=pairs)
    r = co.recontact["births"]
    assert r.value == pytest.approx(1 / 4) and r.err == pytest.approx(math.sqrt(3 / 16 / 4))
    # The median lifetime is 0.4 tau: the short births are 0.2 and 0.3 (too early), the long
    # ones 0.5, 0.9 and the open 1.0.
    assert co.median == pytest.approx(0.4)
    assert co.recontact["short_births"].value == 1.0 and co.recontact["long_births"].value == 0
    assert co.to_dict()["births.recontact"] == pytest.approx(0.25)
    assert math.isnan(ContactOrientation().compute(d, opened, np.ones(6), n, n, st)
                      .recontact["births"].value)  # fmt: skip


def _fabric_sums(rng, blocks, per_block, contacts, nbins=14):
    # Contacts at 2-14 d above the bottom of the base, normals about 135 deg spread by 20 deg:
    # per block, bin (1 d, by the midpoint) and [count, nn_xx, nn_zz, nn_xz] summed over samples.
    sums = np.zeros((blocks, nbins, 4))
    for b in range(blocks):
        for _ in range(per_block):
            zm, n = rng.uniform(2.0, 14.0, contacts), _normals_at(rng, 135.0, 20.0, contacts)
            k = np.floor(zm).astype(int)
            for c, w in enumerate((np.ones(contacts), n[:, 0] ** 2, n[:, 2] ** 2,
                                   n[:, 0] * n[:, 2])):  # fmt: skip
                sums[b, :, c] += np.bincount(k, w, minlength=nbins)
    return sums


def test_the_averaged_profile_keeps_the_fabric_of_the_windows_that_have_it():
    from chuteflow.analysis import FabricProfile, average_windows
    from chuteflow.measure import FABRIC_COLUMNS

    # 6 windows, 2 of them resumed from a checkpoint written before the fabric (NaN there):
    # normals at 135 deg, 1 contact per d^3 in every bin, <n_x n_x> = <n_z n_z> = 1/2 and
    # <n_x n_z> = -0.2 (an anisotropy 0.4 along 135 deg).
    prof = windows(lambda z, t, k: np.full(z.size, 0.58), lambda z, t: 0.1 * z, t_end=6.0)
    per = {"fabric_n": 1.0, "fabric_xx": 0.5, "fabric_zz": 0.5, "fabric_xz": -0.2}
    for c in FABRIC_COLUMNS:
        prof[c] = np.where(prof["window"] < 2, np.nan, per[c])
    p = average_windows(prof, -1.0, 0.0)
    assert p.extra["fabric_windows"].shape == (4, p.z.size, 4)
    fp = FabricProfile().from_profile(p)
    assert fp.contacts == pytest.approx(1.0) and fp.layer_anisotropy.value == pytest.approx(0.4)
    assert fp.layer_axis.value == pytest.approx(135.0) and fp.layer_axis.err == 0.0
    # none of them: no fabric
    for c in FABRIC_COLUMNS:
        prof[c][:] = np.nan
    assert "fabric_windows" not in average_windows(prof, -1.0, 0.0).extra


def test_fabric_profile_reads_the_fabric_and_the_contact_stress_by_height(tmp_path):
    from chuteflow.analysis import FabricProfile, Profile

    # 400 contacts per sample (an anisotropy exp(-2 s^2) = 0.784 for a 20 deg spread), 30
    # samples in blocks of 10, as a contact_fabric.csv of a run before 2026-12-23 has them.
    rng = np.random.default_rng(11)
    sums = _fabric_sums(rng, 3, 10, 400)
    b, k = np.meshgrid(np.arange(3), np.arange(14), indexing="ij")
    table = {"block": b.ravel(), "samples": np.full(b.size, 10), "z_lo": k.ravel() * 1.0,
             "z_hi": k.ravel() + 1.0,
             **{c: sums[:, :, m].ravel() for m, c in enumerate(("count", "nn_xx", "nn_zz",
                                                                 "nn_xz"))}}  # fmt: skip
    # A contact stress whose most compressive axis is at 130 deg with a ratio of 0.4 (the
    # symmetric part: sxz_c and szx_c differ by an antisymmetric part that must not count).
    z = np.arange(0.5, 12.0, 1.0)  # above the base's top at 2 d
    p0, r, a = 10.0, 0.4, math.radians(130.0)
    ones = np.ones(z.size)
    extra = {"sxx_c": (p0 + p0 * r * math.cos(2 * a)) * ones,
             "szz_c": (p0 - p0 * r * math.cos(2 * a)) * ones,
             "sxz_c": (p0 * r * math.sin(2 * a) + 1.0) * ones,
             "szx_c": (p0 * r * math.sin(2 * a) - 1.0) * ones}  # fmt: skip
    p = Profile(z=z, phi=np.where(z < 10.0, 0.58, 0.0), vx=0.2 * z, extra=extra)
    fp = FabricProfile().compute(table, 2.0, p, plug_thickness=2.0)
    inside = (fp.z > 0) & (fp.z < 12)
    assert fp.contacts[inside] == pytest.approx(400 / 12, rel=0.15)
    want = math.exp(-2 * math.radians(20.0) ** 2)
    assert fp.anisotropy[inside] == pytest.approx(want, abs=0.05)
    assert fp.axis[inside] == pytest.approx(135.0, abs=3.0)
    assert fp.stress_axis[inside] == pytest.approx(130.0, abs=1e-9)
    assert fp.stress_ratio[inside] == pytest.approx(0.4, abs=1e-12)
    assert fp.layer == pytest.approx((0.0, 8.0), abs=0.1)  # surface at 10 d, w = 2 d
    assert fp.layer_anisotropy.value == pytest.approx(want, abs=0.01)
    assert 0 < fp.layer_anisotropy.err < 0.01 and 0 < fp.layer_axis.err < 1.0
    assert fp.misalignment.value == pytest.approx(5.0, abs=1.0)
    assert fp.share.value == pytest.approx(want / 0.4, abs=0.03) and fp.share.err > 0
    out = fp.to_dict()
    assert out["share"] == fp.share.value and out["stress_axis"] == pytest.approx(130.0)
    assert len(fp.rows()) == fp.z.size
    assert fp.parts == {}  # the profile has no parts of the stress
    # The same contacts as a profile's windows (per d^3 of a 10 x 10 d footprint, the bins
    # above the base's top): the same fabric, contacts per d^3, errors over the windows.
    p.extra["fabric_windows"] = sums[:, 2:] / 10 / 100.0
    pf = FabricProfile().from_profile(p, plug_thickness=2.0)
    assert pf.z == pytest.approx(z) and pf.contacts == pytest.approx(fp.contacts[2:] / 100)
    for key in ("axis", "anisotropy", "misalignment", "share"):
        assert pf.to_dict()[key] == pytest.approx(out[key], rel=1e-12)
        assert pf.to_dict()[f"{key}_err"] == pytest.approx(out[f"{key}_err"], rel=1e-9)
    with pytest.raises(ValueError, match="no fabric"):
        FabricProfile().from_profile(Profile(z=z, phi=p.phi, vx=p.vx))
    # With them: the normal forces carry a deviator 0.3 p along 130 deg, of which the gap's
    # pull 0.05 p along the same axis and -0.1 of the pressure; the tangential the rest.
    def along(ratio, mean):
        return {"xx": (mean + p0 * ratio * math.cos(2 * a)) * ones,
                "zz": (mean - p0 * ratio * math.cos(2 * a)) * ones,
                "xz": p0 * ratio * math.sin(2 * a) * ones}  # fmt: skip

    normal, gap = along(0.3, 0.9 * p0), along(0.05, -0.1 * p0)
    p.extra.update({f"s{c}_n": normal[c] for c in normal})
    p.extra.update({f"s{c}_g": gap[c] for c in gap})
    parts = FabricProfile().compute(table, 2.0, p, plug_thickness=2.0).parts
    assert parts["stress_touching_normal"] == pytest.approx(0.25)
    assert parts["stress_gap"] == pytest.approx(0.05)
    assert parts["stress_tangential"] == pytest.approx(0.1)
    assert sum(parts[k] for k in ("stress_touching_normal", "stress_gap",
                                  "stress_tangential")) == pytest.approx(0.4)  # fmt: skip
    assert parts["normal_forces"] == pytest.approx(0.25 - fp.layer_anisotropy.value)
    assert parts["pressure_gap"] == pytest.approx(-0.1)
    # Without a profile: the fabric alone; a table without its columns is refused.
    bare = FabricProfile().compute(table, 2.0)
    assert np.isnan(bare.share.value) and np.all(np.isnan(bare.stress_ratio))
    assert bare.layer_anisotropy.value == pytest.approx(want, abs=0.01)
    with pytest.raises(ValueError, match="nn_xz"):
        FabricProfile().compute({k: v for k, v in table.items() if k != "nn_xz"}, 2.0)


def test_errors_text_says_whether_the_wander_between_windows_is_in_the_errors():
    from chuteflow.analyze import errors_text

    jk = {"blocks": 6, "err": {"omega_err.h/2": 0.3}}
    with_ws = {"jackknife": jk, "window_scatter": {"n": 5, "sd": {"omega.h/2": 0.4}}}
    assert errors_text(with_ws).endswith("a jackknife over 6 blocks of the window, the scatter "
                                         "over 5 windows of this flow")  # fmt: skip
    short = {"jackknife": jk, "window_scatter": {"n": 2, "sd": {"omega.h/2": None}}}
    assert "not in them (the flow held level for 2 window(s), 3 needed)" in errors_text(short)
    assert errors_text({}) == "errors: the larger of the fit's own"
