"""The local rheology across steady runs (beyond the paper, SPEC §7).

One steady chute samples a single friction: the momentum balance makes mu = tau / sigma_zz =
tan theta at every height, whatever the shear rate, so a run's own ``mu_I_fit`` can only confirm
that balance. What varies with height is the inertial number I and, with cohesion, the cohesion
number Coh = F_max / (d^2 sigma_zz) (SPEC §7): each run traces the line mu(I, Coh) = tan theta.
Runs at several angles and cohesions together fix the local law. Its form follows what Rognon et
al. found in plane shear (Europhys. Lett. 74, 644 (2006): mu and phi linear in I, with
coefficients that depend on Coh), here to first order in Coh by default:

    mu(I, Coh)  = mu_s + a I + b Coh + c I Coh,        phi(I, Coh) likewise.

Its yield line (I -> 0), mu_s + b Coh = tan theta, says where a chute's shear stops: the plug's
underside lies where sigma_zz = F_max / (d^2 Coh_stop). The law also gives the whole shear-rate
profile on a run's sigma_zz, and from it a plug found by the measurement's own rule (the shear
rate under a tenth of its peak). Both are compared with the measured plug and with eq. 11, for
the joint fit and for the fit made without the run (a prediction).

A law that is local puts every run's points on it. How far each run lies off the joint fit, as
the relative change of I that would bring it back, measures what the law misses: the base, the
plug's edge, nonlocality. Errors are the delete-one jackknife over runs, as a run's points share
its history and are not independent; each error is the larger of the fit's own and the
jackknife's.

Units: lengths in d, stresses in m g / d^2, forces in m g.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import brentq

from .analysis import (
    Analysis,
    PlugFinder,
    cohesion_number,
    jackknife_se,
    linear_fit,
    shear_plug_thickness,
)
from .constants import RHO_S
from .files import atomic_write_text, read_csv, write_csv
from .results import Fitted, clean, judged_at_end, result

#: The terms a law may hold beside its constant, each a function of (I, Coh).
TERMS: dict[str, Any] = {
    "I": lambda i, c: i,
    "coh": lambda i, c: c,
    "I*coh": lambda i, c: i * c,
    "coh^2": lambda i, c: c * c,
}
#: Rognon et al.'s form to first order in Coh.
DEFAULT_TERMS = ("I", "coh", "I*coh")
#: Coh up to which the yield line is searched for tan theta (beyond it: no plug).
COH_SEARCH_MAX = 100.0


@dataclass
class RunPoints:
    """One run's flowing-layer state points (the bins of ``StressRheology.mu_I``) and what the
    plug prediction needs: its sigma_zz profile, surface and measured plug."""

    name: str
    theta: float  #: [deg]
    A: float  #: [m g d]
    bond_number: float  #: F_max / (m g)
    regime: str
    steadiness: str  #: how steady, in words (regime, approach fit's state and gap)
    surface_height: float  #: [d] above the base
    plug_thickness: float  #: [d], measured
    plug_thickness_err: float
    plug_thickness_eq11: float  #: [d]
    z: np.ndarray  #: state points' heights [d]
    inertial: np.ndarray  #: I
    mu: np.ndarray  #: tau / sigma_zz
    phi: np.ndarray
    szz: np.ndarray  #: [m g / d^2]
    profile_z: np.ndarray  #: the whole profile's heights [d]
    profile_szz: np.ndarray  #: and sigma_zz there
    profile_vx: np.ndarray | None = None  #: and the mean velocity [sqrt(g d)]
    profile_vx_err: np.ndarray | None = None
    #: its state point (``replicates.state_point`` as sorted JSON): runs sharing one are
    #: realisations of one bed, whose scatter is a bed's own error; None: not known
    state: str | None = None
    #: which realisation it is (``replicates.realisation``): a continuation is its parent's
    realisation: str | None = None

    @property
    def coh(self) -> np.ndarray:
        return cohesion_number(self.bond_number, self.szz)

    @property
    def inside(self) -> np.ndarray:
        """The profile's bins inside the bed, below its dilute top bin."""
        return self.profile_z < self.surface_height - 0.5

    @property
    def steady(self) -> bool:
        return self.regime == "steady"

    def above(self, base_layer: float) -> RunPoints:
        """The run with its state points less than ``base_layer`` [d] above the base left
        out (the rough base's boundary layer); itself for 0."""
        if base_layer <= 0:
            return self
        keep = self.z >= base_layer
        if not keep.any():
            raise ValueError(f"base_layer = {base_layer:g} d: run {self.name} has no state "
                             f"point above it (its highest is at {self.z.max():.3g} d); "
                             "allowed: below every run's highest point")  # fmt: skip
        return replace(self, z=self.z[keep], inertial=self.inertial[keep], mu=self.mu[keep],
                       phi=self.phi[keep], szz=self.szz[keep])  # fmt: skip


def _steadiness_text(s: dict[str, Any]) -> str:
    out = f"regime {s.get('regime')}"
    until, rule = s.get("until") or {}, s.get("regime_rule") or {}
    # A verdict at max_time is the analysis' end-of-run rule's (it judges such runs afresh).
    reason = (f"at max_time, {rule.get('reason')}" if until and judged_at_end(s)
              and rule.get("reason") else until.get("reason"))  # fmt: skip
    if reason and (s.get("regime") != "steady" or rule.get("basis") == "approach"):
        out += f": {reason}"
    a = s.get("approach") or {}
    if a.get("state"):
        out += f", approach {a['state']}"
        if a.get("gap") is not None:
            out += f" (gap {100 * a['gap']:+.1f} +- {100 * a['gap_err']:.1f} %)"
    return out


#: What ``load_run`` reads of a run's analysis: these keys of summary.json, and two CSV files.
_SUMMARY_KEYS = ("theta", "A", "bond_number", "regime", "until", "regime_rule", "approach",
                 "surface_height", "plug_thickness", "plug_thickness_err", "plug_thickness_eq11")
_RUN_FILES = ("rheology.csv", "profile_mean.csv")


def _analysis_dir(run_dir: str | Path) -> Path:
    d = Path(run_dir)
    a = d / "analysis" if (d / "analysis" / "summary.json").exists() else d
    if not (a / "summary.json").exists():
        raise FileNotFoundError(f"{d}: no summary.json in it or in its analysis/ (run "
                                f"'chuteflow analyze {d}' first)")
    return a


def _state(run_dir: Path, summary: dict[str, Any]) -> tuple[str | None, str | None]:
    # A run's state point (as sorted JSON) and realisation from its config.toml (beside
    # analysis/, or above it where the analysis directory itself is given), else as
    # store_inputs kept them.
    from .replicates import realisation, state_point

    d = run_dir.parent if (run_dir / "summary.json").exists() else run_dir
    if (d / "config.toml").exists():
        return json.dumps(state_point(d), sort_keys=True), realisation(d)
    stored = summary.get("state_point")
    return (None if stored is None else json.dumps(stored, sort_keys=True),
            summary.get("realisation"))  # fmt: skip


def store_inputs(run_dirs: list[str | Path], held_out: list[str | Path],
                 outdir: str | Path) -> Path:
    """What ``load_run`` reads of each run, into ``outdir/inputs/NAME/`` (summary.json cut to
    the keys it reads, with the run's state point and realisation; rheology.csv,
    profile_mean.csv: some kB a run), and ``inputs/runs.json`` naming the runs given to fit
    and those held out, so that a study can be fitted again (``stored_inputs``, ``chuteflow
    rheology --inputs``) once its run directories are gone."""
    inputs = Path(outdir) / "inputs"
    names: dict[str, list[str]] = {"fitted": [], "held_out": []}
    for group, dirs in (("fitted", run_dirs), ("held_out", held_out)):
        for d in dirs:
            a = _analysis_dir(d)
            name = Path(d).name or str(d)
            s = json.loads((a / "summary.json").read_text())
            dest = inputs / name
            dest.mkdir(parents=True, exist_ok=True)
            cut = {k: s[k] for k in _SUMMARY_KEYS if k in s}
            state, which = _state(Path(d), s)
            if state is not None:
                cut["state_point"], cut["realisation"] = json.loads(state), which
            atomic_write_text(dest / "summary.json", json.dumps(cut, indent=1))
            for f in _RUN_FILES:
                if (a / f).exists():
                    atomic_write_text(dest / f, (a / f).read_text())
            names[group].append(name)
    atomic_write_text(inputs / "runs.json", json.dumps(names, indent=1))
    return inputs


def stored_inputs(inputs: str | Path) -> tuple[list[Path], list[Path]]:
    """The run folders of a study's ``inputs/`` (``store_inputs``): (to fit, held out)."""
    d = Path(inputs)
    if not (d / "runs.json").exists() and (d / "inputs" / "runs.json").exists():
        d = d / "inputs"
    if not (d / "runs.json").exists():
        raise FileNotFoundError(f"{inputs}: no runs.json in it or in its inputs/ (a folder "
                                "chuteflow rheology wrote)")
    names = json.loads((d / "runs.json").read_text())
    return [d / n for n in names["fitted"]], [d / n for n in names["held_out"]]


def load_run(run_dir: str | Path) -> RunPoints:
    """A run's state points from its analysis (``DIR/analysis`` or ``DIR`` itself): summary.json,
    rheology.csv and profile_mean.csv, as ``chuteflow analyze`` writes them, and its state
    point from its config.toml (or as ``store_inputs`` kept it)."""
    d = Path(run_dir)
    a = _analysis_dir(d)
    s = json.loads((a / "summary.json").read_text())
    if not (a / "rheology.csv").exists():
        raise FileNotFoundError(f"{a}: no rheology.csv (the run measured no stress, or its "
                                "flowing layer had no sheared bins)")
    _, rh = read_csv(a / "rheology.csv")
    _, pr = read_csv(a / "profile_mean.csv")
    state, which = _state(d, s)
    return RunPoints(
        name=d.name or str(d), theta=float(s["theta"]), A=float(s["A"]),
        bond_number=float(s.get("bond_number") or 0.0), regime=str(s.get("regime")),
        steadiness=_steadiness_text(s), surface_height=float(s["surface_height"]),
        plug_thickness=float(s["plug_thickness"]),
        plug_thickness_err=float(s.get("plug_thickness_err") or math.nan),
        plug_thickness_eq11=float(s.get("plug_thickness_eq11") or 0.0),
        z=rh["z"], inertial=rh["I"], mu=rh["mu"], phi=rh["phi"], szz=rh["szz"],
        profile_z=pr["z"], profile_szz=pr["szz"], profile_vx=pr.get("vx"),
        profile_vx_err=pr.get("vx_err"), state=state, realisation=which)  # fmt: skip


def plug_from_stress(z: np.ndarray, szz: np.ndarray, surface_height: float,
                     szz_stop: float) -> float:
    """The depth [d] below ``surface_height`` where sigma_zz first reaches ``szz_stop`` coming
    down from the surface (linear between bins): the plug's thickness where the shear stops
    above that stress. 0 for no stress (no plug), the whole bed where the base's is below."""
    if not szz_stop > 0:
        return 0.0
    if szz_stop == math.inf or not np.any(szz >= szz_stop):
        return float(surface_height)
    k = int(np.nonzero(szz >= szz_stop)[0].max())  # highest bin at or above the stress
    if k + 1 >= z.size:
        return 0.0
    s0, s1 = szz[k], szz[k + 1]
    zc = z[k] + (z[k + 1] - z[k]) * (s0 - szz_stop) / (s0 - s1) if s0 != s1 else z[k]
    return float(max(surface_height - zc, 0.0))


@dataclass
class _Law:
    """One least-squares fit y = c0 + sum_k c_k term_k(I, Coh) over state points."""

    terms: tuple[str, ...]
    coef: np.ndarray
    err: np.ndarray
    rms: float

    @staticmethod
    def design(terms: tuple[str, ...], inertial: np.ndarray, coh: np.ndarray) -> np.ndarray:
        return np.column_stack([np.ones(inertial.size)]
                               + [TERMS[t](inertial, coh) for t in terms])  # fmt: skip

    @classmethod
    def fit(cls, terms: tuple[str, ...], inertial: np.ndarray, coh: np.ndarray,
            y: np.ndarray) -> _Law:  # fmt: skip
        X = cls.design(terms, inertial, coh)
        if np.linalg.matrix_rank(X) < X.shape[1]:
            raise ValueError("degenerate")
        c, e, rms = linear_fit(X, y)
        return cls(terms, c, e, rms)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> _Law:
        """The law as ``LocalRheology.to_dict`` writes it (its "friction" or "dilatancy")."""
        names = tuple(d["terms"])
        return cls(names[1:], np.array([d[t] for t in names], float),
                   np.array([d.get(f"{t}_err", math.nan) for t in names], float),
                   float(d.get("rms_residual", math.nan)))  # fmt: skip

    def __call__(self, inertial: np.ndarray, coh: np.ndarray) -> np.ndarray:
        return self.design(self.terms, np.asarray(inertial, float),
                           np.asarray(coh, float)) @ self.coef  # fmt: skip

    def at_rest(self, coh: np.ndarray | float) -> np.ndarray:
        """The law at I = 0 (its yield line, for the friction)."""
        c = np.atleast_1d(np.asarray(coh, float))
        return self(np.zeros_like(c), c)

    def inertial_for(self, y: np.ndarray, coh: np.ndarray) -> np.ndarray:
        """The I at which the law gives ``y`` at ``coh`` (every term is at most linear in I)."""
        y, coh = np.asarray(y, float), np.asarray(coh, float)
        slope = self(np.ones_like(coh), coh) - self(np.zeros_like(coh), coh)
        return (y - self(np.zeros_like(coh), coh)) / slope

    def coh_stop(self, tan_theta: float) -> float:
        """The smallest Coh at which the yield line reaches tan theta: 0 where it starts above
        it (no flow at any depth), inf where it never gets there (no plug)."""
        g = lambda c: float(self.at_rest(c)[0]) - tan_theta  # noqa: E731
        if g(0.0) >= 0:
            return 0.0
        grid = np.linspace(0.0, COH_SEARCH_MAX, 2001)
        vals = self.at_rest(grid) - tan_theta
        up = np.nonzero(vals >= 0)[0]
        if up.size == 0:
            return math.inf
        k = int(up[0])
        return float(brentq(g, grid[k - 1], grid[k]))


def _undetermined(runs: list[RunPoints], terms: tuple[str, ...]) -> str | None:
    """Why ``runs`` cannot fix a law with ``terms`` (a rank test alone passes runs at one
    angle: mu constant, fitted as mu = tan theta), or None."""
    if len({round(r.theta, 6) for r in runs}) < 2:
        return (f"runs: all at theta = {runs[0].theta:g} deg; a steady chute has mu = tan theta "
                "at every height, so the law needs runs at two or more angles")
    if any("coh" in t for t in terms) and not any(r.A > 0 for r in runs):
        return "terms: a Coh term needs a cohesive run (A > 0); use --terms I"
    return None


def _check_runs(runs: list[RunPoints], terms: tuple[str, ...]) -> None:
    unknown = [t for t in terms if t not in TERMS]
    if unknown:
        raise ValueError(f"terms: {unknown} unknown; allowed: {', '.join(TERMS)}")
    if len(runs) < 3:
        raise ValueError(f"runs: {len(runs)} given, at least 3 needed (the jackknife leaves "
                         "one out at a time)")
    why = _undetermined(runs, terms)
    if why:
        raise ValueError(why)


def _offset_trend(per_run: list[dict[str, Any]]) -> dict[str, Any]:
    """Does the law miss by the angle? A line through the runs' offsets against theta,
    weighted by 1 / err^2: its slope, and the chi^2 per degree of freedom about it and about
    zero (a law that misses nothing: both near 1, the slope within its error of 0)."""
    q = [r for r in per_run if math.isfinite(r["I_offset_err"]) and r["I_offset_err"] > 0]
    if len(q) < 3 or len({r["theta"] for r in q}) < 2:
        return {}
    th = np.array([r["theta"] for r in q])
    y = np.array([r["I_offset"] for r in q])
    w = 1.0 / np.array([r["I_offset_err"] for r in q])
    X = np.column_stack([np.ones_like(th), th - th.mean()])
    coef, *_ = np.linalg.lstsq(X * w[:, None], y * w, rcond=None)
    cov = np.linalg.inv((X * w[:, None]).T @ (X * w[:, None]))
    chi2 = float((((y - X @ coef) * w) ** 2).sum())
    return {"per_degree": Fitted(float(coef[1]), float(math.sqrt(cov[1, 1]))),
            "chi2_per_dof": chi2 / (len(q) - 2),
            "chi2_per_dof_no_offset": float(((y * w) ** 2).sum()) / len(q), "n": len(q)}


#: The offsets the held-out test reads (each with its error under KEY_err).
_OFFSETS = ("I_offset", "velocity_offset", "phi_offset")


def _usable(q: dict[str, Any], key: str) -> bool:
    return bool(q["steady"] and math.isfinite(q[key]) and math.isfinite(q[key + "_err"])
                and q[key + "_err"] > 0)  # fmt: skip


def _by_state(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    # The rows per state_group, one per realisation (a continuation of a run given beside it
    # is the same bed again).
    out: dict[str, list[dict[str, Any]]] = {}
    seen: set[tuple[str, str]] = set()
    for q in rows:
        which = q.get("realisation")
        if which and (q["state_group"], which) in seen:
            continue
        seen.add((q["state_group"], which or q["run"]))
        out.setdefault(q["state_group"], []).append(q)
    return out


def bed_scatter(per_run: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The scatter of a bed's offsets between its realisations: per offset of
    ``_OFFSETS``, the standard deviation within the groups of steady runs that share a state
    point (``state_group``), pooled over the groups with two or more, and its degrees of
    freedom. A run's window does not sample what is frozen into its realisation; this does.
    {} for an offset without such a group."""
    out: dict[str, dict[str, Any]] = {}
    for key in _OFFSETS:
        groups = _by_state([q for q in per_run if q["steady"] and math.isfinite(q[key])])
        many = [np.array([q[key] for q in g]) for g in groups.values() if len(g) > 1]
        dof = sum(v.size - 1 for v in many)
        if dof:
            ss = sum(float(((v - v.mean()) ** 2).sum()) for v in many)
            out[key] = {"sd": math.sqrt(ss / dof), "dof": dof, "groups": len(many)}
    return out


def held_out_test(fitted: list[dict[str, Any]], held: list[dict[str, Any]],
                  scatter: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """Do the steady held-out runs lie on the law? For I_offset, velocity_offset and phi_offset
    (the dilatancy law's, in phi, not relative): their mean weighted by 1 / err^2 and chi^2
    per degree of freedom about 0, beside the fitted runs' rms of the same, the scatter a run
    shows about a law it is part of. The held-out errors are the law's (the jackknife over
    the fitted runs) and, for the velocity, the measured velocity's: a run's own wander
    beyond its window is in neither, but in the rms.

    With ``scatter`` (:func:`bed_scatter`) for an offset, ``with_bed_scatter`` gives the same
    over the held-out state points (``state_group``): each one's mean offset, with the law's
    error and the bed scatter over the square root of its realisations added in quadrature,
    and the chi^2's p-value: does the law predict a bed within what a bed can tell?"""
    from scipy.stats import chi2 as chi2_dist

    out: dict[str, Any] = {}
    for key in _OFFSETS:
        q = [(h[key], h[key + "_err"]) for h in held if _usable(h, key)]
        f = [r[key] for r in fitted if math.isfinite(r[key])]
        if not q:
            continue
        y, e = np.array(q).T
        w = 1.0 / e**2
        out[key] = {"mean": Fitted(float((w * y).sum() / w.sum()), float(w.sum() ** -0.5)),
                    "chi2_per_dof": float((w * y**2).sum() / y.size), "n": int(y.size),
                    "fitted_rms": float(np.sqrt(np.mean(np.square(f)))) if f else math.nan}
        sc = (scatter or {}).get(key)
        if not sc:
            continue
        groups = _by_state([h for h in held if _usable(h, key)]).values()
        gy = np.array([np.mean([h[key] for h in g]) for g in groups])
        ge2 = np.array([np.mean([h[key + "_err"] ** 2 for h in g]) + sc["sd"] ** 2 / len(g)
                        for g in groups])  # fmt: skip
        chi2 = float((gy**2 / ge2).sum())
        out[key]["with_bed_scatter"] = {
            "bed_scatter": sc["sd"], "bed_scatter_dof": sc["dof"],
            "mean": Fitted(float((gy / ge2).sum() / (1 / ge2).sum()),
                           float((1 / ge2).sum() ** -0.5)),
            "chi2_per_dof": chi2 / gy.size, "p": float(chi2_dist.sf(chi2, gy.size)),
            "n_state_points": int(gy.size)}  # fmt: skip
    return out


def residuals_by_height(points: dict[str, list[Any]],
                        runs: Iterable[str] | None = None) -> dict[str, list[Any]]:
    """Residuals about the laws per 1 d of height above the base (a bin of the profiles; one
    value per run and height): the mean over ``runs`` (names; default: the fitted runs) and
    its error from the runs' scatter, where two or more of them have the height.

    ``points``: ``LocalRheology.points``, or a ``state_points.csv`` it wrote read back as
    columns (``pandas.read_csv(path).to_dict("list")``), so that stored studies can be grouped
    again without their runs (``reports/rheology/by_height.py``)."""
    names_all = np.array(points["run"], object)
    keep = (np.array(points["fitted"], int) == 1 if runs is None
            else np.isin(names_all, list(runs)))  # fmt: skip
    run = names_all[keep]
    z = np.round(np.array(points["z"], float)[keep])
    res = {key: (np.array(points[a], float) - np.array(points[b], float))[keep]
           for key, a, b in (("phi", "phi", "phi_fit"), ("mu", "mu", "mu_fit"),
                             ("I", "I", "I_law"))}  # fmt: skip
    out: dict[str, list[Any]] = {k: [] for k in (
        "z", "runs", "phi_offset", "phi_offset_err", "mu_offset", "mu_offset_err",
        "I_offset", "I_offset_err")}  # fmt: skip
    for h in np.unique(z):
        at = z == h
        names = run[at]
        if len(set(names)) < 2:
            continue
        out["z"].append(float(h))
        out["runs"].append(int(len(set(names))))
        for key, r in res.items():
            per_run = np.array([r[at][names == nm].mean() for nm in dict.fromkeys(names)])
            out[f"{key}_offset"].append(float(per_run.mean()))
            out[f"{key}_offset_err"].append(float(per_run.std(ddof=1) / math.sqrt(per_run.size)))
    return out


#: The columns of ``LocalRheology.points`` (and of ``state_points.csv``).
POINT_COLUMNS = ("run", "fitted", "in_law", "theta", "A", "z", "depth_below_plug", "I", "coh",
                 "mu", "phi", "mu_fit", "phi_fit", "I_law")


def _points_table(runs: list[RunPoints], n_fitted: int, base_layer: float, friction: _Law,
                  dilatancy: _Law) -> dict[str, list[Any]]:  # fmt: skip
    # The rows of LocalRheology.points for ``runs``, the first ``n_fitted`` of them fitted.
    cols: dict[str, list[Any]] = {k: [] for k in POINT_COLUMNS}
    for k, r in enumerate(runs):
        m = r.z.size
        row = {"run": [r.name] * m, "fitted": [int(k < n_fitted)] * m,
               "in_law": (r.z >= base_layer).astype(int).tolist(), "theta": [r.theta] * m,
               "A": [r.A] * m, "z": r.z.tolist(),
               "depth_below_plug": (r.surface_height - r.plug_thickness - r.z).tolist(),
               "I": r.inertial.tolist(), "coh": r.coh.tolist(), "mu": r.mu.tolist(),
               "phi": r.phi.tolist(), "mu_fit": friction(r.inertial, r.coh).tolist(),
               "phi_fit": dilatancy(r.inertial, r.coh).tolist(),
               "I_law": friction.inertial_for(r.mu, r.coh).tolist()}  # fmt: skip
        for key, v in row.items():
            cols[key] += v
    return cols


def points_against(runs: list[RunPoints], study: dict[str, Any]) -> dict[str, list[Any]]:
    """The runs' state points against a stored study's laws (``study``: its
    ``local_rheology.json`` read back), as held-out runs' rows of ``LocalRheology.points``
    (``in_law`` by the study's base layer): to place new runs beside a study whose own runs
    are gone, without fitting again."""
    fr, di = _Law.from_dict(study["friction"]), _Law.from_dict(study["dilatancy"])
    return _points_table(runs, 0, float(study.get("base_layer", 0.0)), fr, di)


def inertial_offset(inertial: np.ndarray, i_law: np.ndarray) -> float:
    """How far a run's bins lie off the friction law, as the relative change of I:
    sum I / sum I_law - 1 (> 0: faster). A mean of ratios would be ruled by the bins near the
    yield line, where I_law is near 0."""
    return float(np.sum(inertial) / np.sum(i_law) - 1.0)


#: What ``LocalRheology`` computes for one run from one law, in this order (each replicate of
#: the jackknife computes them all, for every run).
_PER_RUN = ("I_offset", "coh_stop", "plug_thickness_yield", "plug_thickness_rheology",
            "surface_velocity_law", "phi_offset")  # fmt: skip


class LocalRheology(Analysis):
    """mu(I, Coh) and phi(I, Coh) fitted jointly over the state points of several steady
    runs, the yield line's plugs against the measured ones, each run's offset from the law,
    and the velocity profile the law gives on each run's stress. Runs passed as ``held_out``
    are not fitted: the law predicts them. Errors: the larger of the fit's and the delete-one
    jackknife's over the fitted runs."""

    friction = result("dict term -> Fitted: mu = c_1 + sum c_t t(I, Coh)")
    dilatancy = result("dict term -> Fitted: phi = c_1 + sum c_t t(I, Coh)")
    rms = result("(mu's, phi's) rms residuals over the points")
    per_run = result("list of dicts per fitted run: steadiness, offset of I from the law, "
                     "plugs, surface velocity measured and from the law, offset of phi "
                     "from the dilatancy law (mean over the bins)")
    held_out = result("the same dicts for the held-out runs (not fitted: the law's "
                      "prediction; their *_left_out equal the values)")
    held_out_test = result("do the steady held-out runs lie on the law? for I_offset, "
                           "velocity_offset and phi_offset: the weighted mean (Fitted), chi^2 "
                           "per dof about 0, n; and the fitted runs' rms of each, the scatter "
                           "a run shows about the law it is part of, and with_bed_scatter "
                           "where replicates give it (held_out_test()); {} without held-out "
                           "runs")
    bed_scatter = result("per offset (I, velocity, phi): the standard deviation between "
                         "realisations of one state point (runs sharing ``state_group``), "
                         "pooled, with its dof (bed_scatter()); {} without replicates")
    velocity = result("dict run -> (z, the law's velocity) on the run's profile grid, from the "
                      "measured velocity at its lowest state point [d, sqrt(g d)]")
    points = result("dict of per-point columns (run, fitted, theta, A, z, I, coh, mu, phi, "
                    "fits)")
    offset_trend = result("the runs' I_offset against theta, weighted by their errors: "
                          "per_degree (Fitted, 1/deg), chi2 per dof about it and about no "
                          "offset, n; {} without 3 runs of known error at 2 angles")
    undetermined_without = result("runs without which the rest do not fix the law: while "
                                  "any, the jackknife and so every error is NaN")
    by_height = result("per 1 d of height above the base, over the fitted runs' points, those "
                       "in the base layer included: z [d], runs, and the mean of phi - "
                       "phi_law, mu - mu_law and I - I_law with their errors from the runs' "
                       "scatter (dict of lists): is the law local down to the base?")

    def __init__(self, terms: tuple[str, ...] = DEFAULT_TERMS, base_layer: float = 0.0) -> None:
        """``base_layer`` [d]: state points less than this above the base are left out of the
        laws and of every run's numbers (the rough base packs the grains beside it looser
        than the law; ``by_height`` shows that layer either way)."""
        if not (math.isfinite(base_layer) and base_layer >= 0):
            raise ValueError(f"base_layer = {base_layer}: allowed: a height >= 0 [d]")
        self.terms = tuple(terms)
        self.base_layer = float(base_layer)

    def in_law(self, r: RunPoints) -> RunPoints:
        """Run ``r`` with only the state points the law is fitted to and judges."""
        return r.above(self.base_layer)

    def _fit(self, runs: list[RunPoints]) -> tuple[_Law, _Law]:
        why = _undetermined(runs, self.terms)
        if why:
            raise ValueError(why)
        inertial = np.concatenate([r.inertial for r in runs])
        coh = np.concatenate([r.coh for r in runs])
        mu = np.concatenate([r.mu for r in runs])
        phi = np.concatenate([r.phi for r in runs])
        return (_Law.fit(self.terms, inertial, coh, mu),
                _Law.fit(self.terms, inertial, coh, phi))  # fmt: skip

    @staticmethod
    def _rate(law: _Law, r: RunPoints) -> tuple[np.ndarray, np.ndarray]:
        """The shear rate [1/tau] the law gives on run ``r``'s sigma_zz profile at mu = tan
        theta, gdot = I_law sqrt(sigma_zz / rho_s) / d (0 where the law has no flow), and the
        profile bins inside the bed."""
        tan_theta = math.tan(math.radians(r.theta))
        zp, szz = r.profile_z, np.maximum(r.profile_szz, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            coh = np.where(szz > 0, cohesion_number(r.bond_number, szz), np.inf)
            i_law = np.nan_to_num(law.inertial_for(np.full(zp.size, tan_theta), coh), nan=0.0)
        return np.clip(i_law, 0.0, None) * np.sqrt(szz / RHO_S), r.inside

    @classmethod
    def _plug(cls, law: _Law, r: RunPoints) -> tuple[float, float, float]:
        """For run ``r``: (Coh_stop, the yield line's plug, the law's plug by the measurement's
        rule). The second is where the law's I reaches 0; the third where the shear rate the
        law gives on the run's sigma_zz profile falls below PlugFinder's fraction of its
        peak, as the measured plug is found, so the two compare like for like."""
        rate, inside = cls._rate(law, r)
        zp = r.profile_z
        top = float(rate[inside].max()) if inside.any() else 0.0
        w_rate = shear_plug_thickness(zp, rate, r.surface_height, inside,
                                      PlugFinder.rate_frac * top)  # fmt: skip
        if r.bond_number <= 0:
            return math.inf, 0.0, w_rate
        cs = law.coh_stop(math.tan(math.radians(r.theta)))
        stop = math.inf if cs == 0 else r.bond_number / cs
        return cs, plug_from_stress(zp, r.profile_szz, r.surface_height, stop), w_rate

    @staticmethod
    def _velocity_bins(r: RunPoints) -> tuple[int, int]:
        """The profile bins the law's velocity runs between: the run's lowest state point and
        its top bin inside the bed ((-1, -1) without a measured velocity or such a span)."""
        if r.profile_vx is None or not r.inside.any() or r.z.size == 0:
            return -1, -1
        k0 = int(np.argmin(np.abs(r.profile_z - r.z.min())))
        k1 = int(np.nonzero(r.inside)[0].max())
        return (k0, k1) if k1 > k0 else (-1, -1)

    @classmethod
    def _velocity(cls, law: _Law, r: RunPoints) -> np.ndarray:
        """The velocity the law gives on run ``r``'s profile grid: the law's shear rate
        integrated up from the measured velocity at the run's lowest state point (the base's
        slip and the layer beside it are boundary conditions, not the law's); NaN outside
        ``_velocity_bins``."""
        zp = r.profile_z
        u = np.full(zp.size, np.nan)
        k0, k1 = cls._velocity_bins(r)
        if k1 < 0:
            return u
        rate, _ = cls._rate(law, r)
        dz = np.diff(zp[k0:k1 + 1])
        gain = np.concatenate([[0.0], np.cumsum(0.5 * (rate[k0:k1] + rate[k0 + 1:k1 + 1]) * dz)])
        u[k0:k1 + 1] = r.profile_vx[k0] + gain
        return u

    @classmethod
    def _numbers(cls, law: _Law, dilatancy: _Law, r: RunPoints) -> np.ndarray:
        """``_PER_RUN`` for run ``r`` from the friction ``law`` and the ``dilatancy`` law."""
        offset = inertial_offset(r.inertial, law.inertial_for(r.mu, r.coh))
        cs, w_yield, w_rate = cls._plug(law, r)
        _, k1 = cls._velocity_bins(r)
        u_s = cls._velocity(law, r)[k1] if k1 >= 0 else math.nan
        # Is the packing local too? phi measured minus the law's at the bins' own (I, Coh).
        phi_offset = float(np.mean(r.phi - dilatancy(r.inertial, r.coh)))
        return np.array([offset, cs, w_yield, w_rate, u_s, phi_offset])

    def _run_dict(self, r: RunPoints, own: np.ndarray, err: np.ndarray,
                  left_out: np.ndarray, fitted: bool) -> dict[str, Any]:  # fmt: skip
        q = dict(zip(_PER_RUN, own.tolist(), strict=True))
        e = dict(zip(_PER_RUN, err.tolist(), strict=True))
        lo = dict(zip(_PER_RUN, left_out.tolist(), strict=True))
        k0, k1 = self._velocity_bins(r)
        u_s = u_s_err = u_0 = gain_err = math.nan
        if k1 >= 0:
            u_s, u_0 = float(r.profile_vx[k1]), float(r.profile_vx[k0])
            ve = r.profile_vx_err
            if ve is not None:
                u_s_err, gain_err = float(ve[k1]), float(math.hypot(ve[k0], ve[k1]))
        # The velocity gained across the layer the law applies to, measured against the law's:
        # the flow rate's test, where I_offset weighs every bin alike.
        gain, gain_law = u_s - u_0, q["surface_velocity_law"] - u_0
        ratio = gain / gain_law if gain_law > 0 else math.nan
        return {
            "run": r.name, "fitted": fitted, "theta": r.theta, "A": r.A,
            "steady": r.steady, "steadiness": r.steadiness, "n_points": int(r.z.size),
            "I_offset": q["I_offset"], "I_offset_err": e["I_offset"],
            "coh_stop": q["coh_stop"],
            "plug_thickness": r.plug_thickness, "plug_thickness_err": r.plug_thickness_err,
            "plug_thickness_rheology": q["plug_thickness_rheology"],
            "plug_thickness_rheology_err": e["plug_thickness_rheology"],
            "plug_thickness_left_out": lo["plug_thickness_rheology"],
            "plug_thickness_yield": q["plug_thickness_yield"],
            "plug_thickness_yield_err": e["plug_thickness_yield"],
            "plug_thickness_yield_left_out": lo["plug_thickness_yield"],
            "plug_thickness_eq11": r.plug_thickness_eq11,
            "surface_velocity": u_s, "surface_velocity_err": u_s_err,
            "surface_velocity_law": q["surface_velocity_law"],
            "surface_velocity_law_err": e["surface_velocity_law"],
            "surface_velocity_left_out": lo["surface_velocity_law"],
            "velocity_offset": ratio - 1.0,
            "velocity_offset_err": abs(ratio) * math.hypot(gain_err / gain,
                                                           e["surface_velocity_law"] / gain_law)
            if gain != 0 else math.nan,
            "phi_offset": q["phi_offset"], "phi_offset_err": e["phi_offset"],
            "phi_offset_left_out": lo["phi_offset"],
        }  # fmt: skip

    def compute(self, runs: list[RunPoints],
                held_out: list[RunPoints] | None = None) -> LocalRheology:  # fmt: skip
        whole = list(runs) + list(held_out or [])
        runs = [self.in_law(r) for r in runs]
        held = [self.in_law(r) for r in held_out or []]
        _check_runs(runs, self.terms)
        try:
            fr, di = self._fit(runs)
        except ValueError:
            raise ValueError(f"terms {self.terms}: the runs' points do not determine them "
                             "(too few distinct theta, A or I); use fewer terms") from None
        self._law = fr
        n, every = len(runs), runs + held
        names = ("1",) + self.terms
        # Delete-one jackknife over the fitted runs: coefficients and every run's numbers.
        nq = len(_PER_RUN)
        reps_f, reps_d, reps_q = [], [], []
        self.undetermined_without = []
        for k in range(n):
            try:
                f_k, d_k = self._fit(runs[:k] + runs[k + 1:])
            except ValueError:
                self.undetermined_without.append(runs[k].name)
                reps_f.append(np.full(len(names), np.nan))
                reps_d.append(np.full(len(names), np.nan))
                reps_q.append(np.full((len(every), nq), np.nan))
                continue
            reps_f.append(f_k.coef)
            reps_d.append(d_k.coef)
            reps_q.append(np.array([self._numbers(f_k, d_k, r) for r in every]))

        def jk(reps: list[np.ndarray]) -> np.ndarray:
            # NaN where a replicate is (an undetermined law, a run without a velocity)
            a = np.array(reps)
            return np.array([jackknife_se(a[:, j]) if np.all(np.isfinite(a[:, j]))
                             else math.nan for j in range(a.shape[1])])  # fmt: skip

        def widened(own: np.ndarray, reps: list[np.ndarray]) -> np.ndarray:
            j = jk(reps)
            return np.where(np.isfinite(j), np.maximum(own, j), np.nan)

        ef, ed = widened(fr.err, reps_f), widened(di.err, reps_d)
        self.friction = {t: Fitted(float(c), float(e)) for t, c, e in zip(names, fr.coef, ef,
                                                                           strict=True)}
        self.dilatancy = {t: Fitted(float(c), float(e)) for t, c, e in zip(names, di.coef, ed,
                                                                            strict=True)}
        self.rms = (fr.rms, di.rms)
        err = jk([q.ravel() for q in reps_q]).reshape(len(every), nq)
        own = [self._numbers(fr, di, r) for r in every]
        # Replicate k's numbers for fitted run k are the law's without the run: a prediction.
        self.per_run = [self._run_dict(r, own[k], err[k], reps_q[k][k], True)
                        for k, r in enumerate(runs)]  # fmt: skip
        self.held_out = [self._run_dict(r, own[n + k], err[n + k], own[n + k], False)
                         for k, r in enumerate(held)]  # fmt: skip
        first: dict[str | None, str] = {}
        for r, q in zip(every, self.per_run + self.held_out, strict=True):
            # runs of no known state point are beds of their own
            q["state_group"] = first.setdefault(r.state, r.name) if r.state else r.name
            q["realisation"] = r.realisation
        self.bed_scatter = bed_scatter(self.per_run + self.held_out)
        self.held_out_test = held_out_test(self.per_run, self.held_out, self.bed_scatter)
        self.velocity = {r.name: (r.profile_z, self._velocity(fr, r)) for r in every}
        self.points = _points_table(whole, n, self.base_layer, fr, di)
        self.by_height = residuals_by_height(self.points)
        self.offset_trend = _offset_trend(self.per_run)
        return self

    def mu(self, inertial: Any, coh: Any) -> np.ndarray:
        """The fitted friction law at (I, Coh)."""
        return self._law(np.asarray(inertial, float), np.asarray(coh, float))

    def inertial_at(self, mu: Any, coh: Any) -> np.ndarray:
        """The I at which the fitted law gives ``mu`` at ``coh``."""
        return self._law.inertial_for(mu, coh)

    def coh_stop(self, theta: float) -> float:
        """The Coh beyond which the fitted law has no flow at angle ``theta`` [deg]."""
        return self._law.coh_stop(math.tan(math.radians(theta)))

    def to_dict(self) -> dict[str, Any]:
        def law(f: dict[str, Any], rms: float) -> dict[str, Any]:
            out: dict[str, Any] = {"terms": list(f)}
            for t, v in f.items():
                out.update(v.items(t))
            out["rms_residual"] = rms
            return out

        return clean({"friction": law(self.friction, self.rms[0]),
                      "dilatancy": law(self.dilatancy, self.rms[1]),
                      "errors": "larger of the fit's and the delete-one jackknife's over runs",
                      "undetermined_without": self.undetermined_without,
                      "offset_trend": _fitted_items(self.offset_trend),
                      "held_out_test": _fitted_items(self.held_out_test),
                      "bed_scatter": self.bed_scatter,
                      "base_layer": self.base_layer,
                      "by_height": self.by_height,
                      "runs": self.per_run, "held_out": self.held_out})  # fmt: skip


def _fitted_items(d: dict[str, Any]) -> dict[str, Any]:
    # Fitted values as name and name_err side by side, in nested dicts too.
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Fitted):
            out.update(v.items(k))
        else:
            out[k] = _fitted_items(v) if isinstance(v, dict) else v
    return out


def _load_steady(run_dirs: list[str | Path], include_unsteady: bool) -> list[RunPoints]:
    import sys

    runs = [load_run(d) for d in run_dirs]
    kept = [r for r in runs if include_unsteady or r.steady]
    for r in runs:
        if r not in kept:
            print(f"chuteflow rheology: {r.name} left out ({r.steadiness})", file=sys.stderr)
    return kept


def fit_runs(run_dirs: list[str | Path], terms: tuple[str, ...] = DEFAULT_TERMS,
             include_unsteady: bool = False, held_out: list[str | Path] | None = None,
             base_layer: float = 0.0) -> tuple[LocalRheology, list[RunPoints]]:
    """The local law over the steady runs among ``run_dirs``, predicting the runs
    ``held_out`` (not fitted; the unsteady among them are predicted but not counted in
    ``held_out_test``), and the runs it was fitted to and then predicted. Fitted runs the
    regime rule did not call steady are left out (named on stderr) unless
    ``include_unsteady``; ``base_layer``: as :class:`LocalRheology`'s. Bad input raises
    ValueError or FileNotFoundError before any fit."""
    lr = LocalRheology(terms, base_layer)  # its settings refused before any run is read
    kept = _load_steady(run_dirs, include_unsteady)
    held = [load_run(d) for d in held_out or []]
    names = [r.name for r in kept + held]
    twice = sorted({x for x in names if names.count(x) > 1})
    if twice:
        raise ValueError(f"runs: {', '.join(twice)} given twice (a held-out run must not be "
                         "fitted, and run directories need distinct names)")
    return lr.compute(kept, held), kept + held


def write_local_rheology(lr: LocalRheology, runs: list[RunPoints], outdir: str | Path) -> None:
    """``local_rheology.json``, ``state_points.csv``, ``plugs.csv`` (one row per run, fitted
    and held out), ``velocity_profiles.csv`` and the figures ``local_rheology.png`` and
    ``velocity_from_law.png`` into ``outdir``; ``runs``: the fitted runs, then the held out."""
    from . import figures

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "local_rheology.json", json.dumps(lr.to_dict(), indent=1))
    write_csv(out / "state_points.csv", lr.points, fmt=".8g")
    write_csv(out / "plugs.csv", rows=lr.per_run + lr.held_out, fmt=".6g")
    cols: dict[str, list[Any]] = {k: [] for k in ("run", "z", "vx", "vx_err", "vx_law")}
    for r in runs:
        zp, u = lr.velocity[r.name]
        nan = np.full(zp.size, np.nan)
        cols["run"] += [r.name] * zp.size
        cols["z"] += zp.tolist()
        cols["vx"] += (nan if r.profile_vx is None else r.profile_vx).tolist()
        cols["vx_err"] += (nan if r.profile_vx_err is None else r.profile_vx_err).tolist()
        cols["vx_law"] += u.tolist()
    write_csv(out / "velocity_profiles.csv", cols, fmt=".6g")
    figures.local_rheology(lr, runs, out / "local_rheology.png")
    figures.velocity_from_law(lr, runs, out / "velocity_from_law.png")
