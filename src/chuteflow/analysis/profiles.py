"""Time-averaged profiles (SPEC §7): :class:`Profile`, the averaging of the sampled windows
of ``profiles.csv`` and the free surface."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..constants import RHO_S
from ..measure.profiles import FABRIC_COLUMNS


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
    the base top. ``extra["phi_windows"]`` and ``extra["vx_windows"]`` keep each window's phi
    and v_x (for errors that know time or the bins' correlation),
    ``extra["fabric_windows"]`` the fabric (window, bin, FABRIC_COLUMNS) of the windows that
    have it (``analysis.FabricProfile``)."""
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
    fabric = None
    if all(k in prof for k in FABRIC_COLUMNS):  # profiles.csv has them since 2026-12-23
        a = np.stack([[prof[k][prof["window"] == w] for k in FABRIC_COLUMNS] for w in wins])
        known = np.isfinite(a).all(axis=(1, 2))  # not a window resumed from before them
        if known.any():
            fabric = np.moveaxis(a[known], 1, 2)  # (window, bin, column)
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
               "phi_windows": stack["phi"][:, keep], "vx_windows": stack["vx"][:, keep],
               "t_span": np.array([t0, t1]),
               **{k: mean[k][keep] for k in (*contact, *parts)},
               **({} if fabric is None else {"fabric_windows": fabric[:, keep]})},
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
