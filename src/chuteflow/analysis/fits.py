"""Bagnold and modified-Bagnold fits of the velocity profile, Omega (eq. 14), the momentum
balance, and the rheology from the measured stress: the direct constitutive fit,
mu(I), phi(I) and the cohesion number."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import OptimizeWarning, curve_fit

from ..constants import RHO_S
from ..results import NAN, Fitted, pm_text, result
from .base import MAXFEV, Analysis, linear_fit
from .profiles import Profile


def bagnold_velocity(z, kappa, c, h, v_slip=0.0):
    """Eq. 12: v = v_slip + (2/3) sqrt(c/kappa) [h^1.5 - (h - z)^1.5], for 0 <= z <= h."""
    zz = np.minimum(z, h)
    return v_slip + (2.0 / 3.0) * np.sqrt(c / kappa) * (h**1.5 - (h - zz) ** 1.5)


def modified_bagnold_velocity(z, kappa, beta, c, h, v_slip=0.0):
    """Solution of kappa gdot^2 + beta gdot = c (h - z) with v(0) = v_slip (SPEC §7, eq. A5
    corrected): v = 2/(3 c sqrt(kappa)) [(kappa G^2 + c h)^1.5 - (kappa G^2 + c (h-z))^1.5] - G z,
    G = beta / (2 kappa); above h (the plug) v stays at v(h). Written without that difference
    of large numbers, which loses every digit as kappa -> 0 (a Bingham layer, the cohesive
    flows' own): with a(s) = 4 c s / (beta + sqrt(beta^2 + 4 kappa c s)) at s = h and h - z,
    v = v_slip + z [3 beta (a_h + a_z) + 2 kappa (a_h^2 + a_h a_z + a_z^2)]
    / [6 (2 beta + kappa (a_h + a_z))], which is eq. 12 at beta = 0, c z (2h - z) / (2 beta) at
    kappa = 0, and defined for kappa < 0 while the root is real."""
    zz = np.minimum(z, h)
    a_h, a_z = (2.0 * modified_bagnold_rate(x, kappa, beta, c, h) for x in (0.0, zz))
    num = 3.0 * beta * (a_h + a_z) + 2.0 * kappa * (a_h * a_h + a_h * a_z + a_z * a_z)
    return v_slip + zz * num / (6.0 * (2.0 * beta + kappa * (a_h + a_z)))


def modified_bagnold_rate(z, kappa, beta, c, h):
    """gdot(z) [1/tau], the root of kappa gdot^2 + beta gdot = c s, s = h - z >= 0, as
    2 c s / (beta + sqrt(beta^2 + 4 kappa c s)): -G + sqrt(G^2 + c s / kappa) without its
    cancellation as kappa -> 0 (c s / beta there; sqrt(c s / kappa) at beta = 0)."""
    cs = c * np.maximum(h - z, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cs > 0, 2.0 * cs / _beta_plus_root(kappa, beta, cs), 0.0)


def _beta_plus_root(kappa, beta, cs):
    # beta + sqrt(beta^2 + 4 kappa cs), the sum that replaces the law's difference of large
    # numbers (NaN where the root is imaginary, kappa < 0 deep enough).
    root = np.asarray(beta, float) ** 2 + 4.0 * np.asarray(kappa, float) * cs
    with np.errstate(invalid="ignore"):
        return np.where(root >= 0, beta + np.sqrt(np.maximum(root, 0.0)), math.nan)


def linear_share(kappa, beta, c, depth):
    """The linear term's share of the rate-dependent stress on the modified Bagnold law,
    beta gdot / (kappa gdot^2 + beta gdot) = Omega / (1 + Omega) (eq. 14), at ``depth`` [d]
    below the law's yield point, where that stress is c depth [m g/d^2]:
    2 beta / (beta + sqrt(beta^2 + 4 kappa c depth)) [1]. It is 1 for a Bingham layer
    (kappa = 0, where Omega diverges), 0 for Bagnold's (beta = 0) and 1/2 at the depth
    ``linear_layer``; smooth through kappa = 0 (above 1 where kappa < 0), so its errors
    propagate where Omega's cannot. NaN where the root is imaginary."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return 2.0 * np.asarray(beta, float) / _beta_plus_root(kappa, beta, c * depth)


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
            with warnings.catch_warnings():  # an infinite covariance is the fit's answer there
                warnings.simplefilter("ignore", OptimizeWarning)
                po, pc = curve_fit(model, z, v, p0=p0, sigma=sigma, bounds=bounds,
                                   maxfev=MAXFEV)  # fmt: skip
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
                label=f"modified, kappa = {pm_text(self.kappa.value, self.kappa.err)}, beta = "
                f"{pm_text(self.beta.value, self.beta.err)}")
        return ax


#: Heights (fractions of the flowing thickness h) where Omega is reported.
OMEGA_HEIGHTS = (("h/4", 0.25), ("h/2", 0.5), ("3h/4", 0.75))


OMEGA_BOUND_CAP = 1e9  # a lower bound of Omega where kappa <= 0 in most draws (JSON has no inf)


def kappa_resolved(kappa: float | None, kappa_err: float | None) -> bool:
    """Whether a fitted Bagnold coefficient ``kappa`` [m/d] lies above 0 by more than its error
    ``kappa_err`` (not judged, so True for kappa > 0, where the error is unknown). Only then has
    Omega = beta / (kappa gdot) (eq. 14) a value: where kappa is 0 within its error, Omega is
    only bounded below (:meth:`OmegaRatio.lower_bound`) and the linear share Omega / (1 +
    Omega) is what the flow determines; a fit held at its bound kappa = 1e-8 would otherwise
    report an Omega of ~1e10."""
    if kappa is None or not math.isfinite(kappa) or kappa <= 0:
        return False
    return kappa_err is None or not math.isfinite(kappa_err) or kappa_err < kappa


@dataclass
class OmegaRatio(Analysis):
    """Omega = beta / (kappa gdot) (eq. 14), the linear term's stress against Bagnold's, at
    h/4, h/2, 3h/4 with the fit's own gdot; its error from the covariance of (kappa, beta),
    and h where the fit found it (``draws`` Monte-Carlo draws; half the 16-84 % range, robust
    to draws with kappa near 0). ``linear_share`` = Omega / (1 + Omega) at the same heights
    (:func:`linear_share`), from the same draws, those with kappa <= 0 included: where kappa
    is 0 within its errors Omega has no value (only ``lower_bound``), the share has one, near
    1, with an error, and it averages across runs. ``omega`` holds beta / (kappa gdot) as
    fitted even then (a fit at kappa's bound gives ~1e10): the summary keeps it only where
    :func:`kappa_resolved` (``analyze.settle_omega``)."""

    draws: int = 2000
    seed: int = 0
    omega = result("{'h/4': Fitted, 'h/2': ..., '3h/4': ...} (dimensionless)")
    linear_share = result("{'h/4': Fitted, ...}: Omega / (1 + Omega) [1]")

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
        everyone = draws[draws[:, 2] > 0]
        draws = everyone[(everyone[:, 0] > 0) & (everyone[:, 1] >= 0)]
        self.omega, self.linear_share = {}, {}
        kk, bb, hh = everyone.T
        for name, frac in OMEGA_HEIGHTS:
            value = float(b / (k * fit.shear_rate(frac * fit.h)))
            err = math.nan
            if draws.shape[0] > 10:
                gd = fit.shear_rate(frac * draws[:, 2], *draws.T)
                err = _half_range(draws[:, 1] / (draws[:, 0] * gd))
            share = linear_share(k, b, fit.c, (1.0 - frac) * fit.h)
            drawn = linear_share(kk, bb, fit.c, (1.0 - frac) * hh)
            self.omega[name] = Fitted(value, err)
            self.linear_share[name] = Fitted(float(share), _half_range(drawn))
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
            # inf as the largest double: NumPy interpolates two infs to NaN.
            om = np.minimum(om, np.finfo(float).max)
            out[name] = min(float(np.quantile(om, level)), OMEGA_BOUND_CAP)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {**_by_height("omega", self.omega), **_by_height("linear_share",
                                                                self.linear_share)}


def _half_range(x: np.ndarray) -> float:
    # Half the 16-84 % range of the finite draws (NaN with 10 or fewer).
    x = x[np.isfinite(x)]
    if x.size <= 10:
        return math.nan
    q16, q84 = np.percentile(x, [16, 84])
    return float(0.5 * (q84 - q16))


def _by_height(name: str, numbers: dict[str, Fitted]) -> dict[str, Any]:
    # {'h/4': Fitted, ...} as the summary holds it: values and errors apart.
    return {name: {h: o.value for h, o in numbers.items()},
            f"{name}_err": {h: o.err for h, o in numbers.items()}}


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
    propagation, the fit's kappa-beta covariance kept); ``linear_share`` = beta / (beta +
    kappa gdot) = Omega / (1 + Omega) there, for any sign of kappa."""

    fitted = result("whether enough bins took part")
    kappa = result("Fitted kappa [m/d]")
    beta = result("Fitted beta [m/(d tau)]")
    tau_c = result("yield traction at the plug interface [m g/d^2]")
    rms_residual = result("rms of the fit's residual [m g/d^2]")
    omega = result("{'h/4': Fitted, 'h/2': ..., '3h/4': ...} (dimensionless)")
    linear_share = result("{'h/4': Fitted, ...}: Omega / (1 + Omega) [1]")

    def compute(self, p: Profile, h_flow: float) -> StressFit:
        assert p.tau is not None
        g = p.shear_rate()
        sel = (p.z > 1.5) & (p.z < h_flow - 0.5) & (g > 0)
        self.tau_c = float(np.interp(h_flow, p.z, p.tau))
        self.fitted = bool(sel.sum() >= 3)
        self.kappa = self.beta = NAN
        self.rms_residual = math.nan
        self.omega = {name: NAN for name, _ in OMEGA_HEIGHTS}
        self.linear_share = dict(self.omega)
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
                rate = b + k * gd
                if gd > 0 and rate != 0:
                    grad = np.array([-b * gd, k * gd]) / rate**2  # dS / d(kappa, beta)
                    self.linear_share[name] = Fitted(float(b / rate), float(np.sqrt(max(
                        grad @ cov @ grad, 0.0))))  # fmt: skip
        return self

    def to_dict(self) -> dict[str, Any]:
        if not self.fitted:
            return {}
        return {**self.kappa.items("kappa"), **self.beta.items("beta"), "tau_c": self.tau_c,
                "rms_residual": self.rms_residual, **_by_height("omega", self.omega),
                **_by_height("linear_share", self.linear_share)}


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
