"""Realisations of one state point: is a quoted error a run's own? (Beyond the paper.)

Every fitted number of a run's analysis carries an error from its averaging window (the fit's,
a jackknife over the window's blocks, the scatter over earlier windows of the same flow). A
window cannot sample what is frozen into a realisation: the rough base's random packing, the
bed's slow wander over longer than the run, the history that led to its steady state. Runs
whose configuration differs only in ``run.seed`` are such realisations, and their scatter is
a number's whole error. :class:`Replicates` groups runs by their state point
(:func:`state_point`) and sets, for every number the summary gives with an error, the scatter
between realisations against the quoted errors: chi^2 per degree of freedom about the
group's weighted mean, pooled over the groups, and its square root, the factor by which the
quoted error understates a realisation's. The factor has a 68 % interval from the chi^2
distribution; with 3 or 4 realisations of one state point it spans about a factor of two.

Units: those of each number (``chuteflow.results.KEYS``).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .analysis import Analysis
from .config import ConfigError, from_dict, tomllib
from .files import atomic_write_text, write_csv
from .results import JACKKNIFE_ERRORS, KEYS, clean, lookup, result

#: The settings that make a state point: the physics, the box and the averaging. Left out:
#: run.seed (what makes a realisation), how a run stops or settles, the engine, and output
#: settings that neither bin nor average.
STATE_SETTINGS: dict[str, tuple[str, ...] | None] = {
    "contact": None,  # all of it
    "geometry": None,
    "run": ("theta", "dt", "average_time", "steady_windows", "replicate"),
    "output": ("sample_every", "profile_window", "profile_dz", "lifetime_time",
               "lifetime_every", "cluster_age", "cluster_range", "lifetime_zlo",
               "lifetime_zhi"),
}  # fmt: skip


#: The numbers ``chuteflow replicates`` prints per state point (all are in its files). Omega
#: itself is not among them: where a realisation's kappa is 0 within its errors it has no
#: Omega (only a bound), so Omega's mean would be over some seeds; the linear share has one.
HEADLINE = ("until.flow_time", "regime_rule.ke_per_grain", "plug_thickness",
            "modified_bagnold.beta", "linear_share.h/2", "stress_fit.linear_share.h/2",
            "contact_lifetimes.survival_0.3tau")


def _error_keys() -> dict[str, str]:
    # Every number of the results schema that has an error key: name -> its error's name.
    out = {k: k + "_err" for k in KEYS if k + "_err" in KEYS}
    out.update(JACKKNIFE_ERRORS)
    return dict(sorted(out.items()))


#: Every number of ``summary.json`` that carries an error, with its error's key.
ERROR_KEYS: dict[str, str] = _error_keys()
#: Numbers with no error whose scatter between realisations is worth knowing too.
NO_ERROR_KEYS = ("surface_height", "until.flow_time",
                 "plug_thickness_velocity", "contact_lifetimes.fraction_longer_than_0.3tau")


def state_point(run_dir: str | Path) -> dict[str, Any]:
    """What a run shares with its realisations (:data:`STATE_SETTINGS`) from its
    ``config.toml``, and its number of flowing grains from ``setup.json`` (a continued run's
    geometry is its parent's)."""
    d = Path(run_dir)
    if not (d / "config.toml").exists():
        raise FileNotFoundError(f"{d}: no config.toml (a chuteflow run directory)")
    try:
        cfg = from_dict(tomllib.loads((d / "config.toml").read_text())).model_dump()
    except (ConfigError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{d / 'config.toml'}: {err}") from None
    out: dict[str, Any] = {}
    for section, keys in STATE_SETTINGS.items():
        values = cfg[section]
        out[section] = {k: values[k] for k in keys or sorted(values)}
    if (d / "setup.json").exists():
        out["n_flowing"] = json.loads((d / "setup.json").read_text()).get("n_flowing")
    return out


def _parent(run_dir: Path, start_from: str) -> Path | None:
    # The run that run.start_from names, as given, as its run recorded it resolved, or beside
    # this one by name; None where none of them holds a run.
    s = run_dir / "analysis" / "summary.json"
    recorded = (json.loads(s.read_text()).get("start_from") or {}).get("start_from") \
        if s.exists() else None  # fmt: skip
    for cand in (Path(start_from), Path(recorded or start_from),
                 run_dir.parent / Path(start_from).name):  # fmt: skip
        if (cand / "config.toml").exists():
            return cand
    return None


def realisation(run_dir: str | Path) -> str:
    """Which realisation a run is, in words: the seed of the run from rest it descends from by
    ``run.start_from`` (its base and packing; its base's own where ``run.base_seed`` sets
    one), with the seed of every tiling on the way (the copies' kicks); where an ancestor is
    not at hand, its directory's name. Runs of one state point and one realisation are one
    bed, not replicates."""
    d, tilings = Path(run_dir), []
    for _ in range(1000):
        run = from_dict(tomllib.loads((d / "config.toml").read_text())).run
        if run.start_from is None:
            base = ([] if run.base_seed in (None, run.seed) else
                    [f"the base of seed {run.base_seed}"])  # fmt: skip
            return ", ".join([f"seed {run.seed}", *base, *reversed(tilings)])
        if tuple(run.replicate) != (1, 1):
            tilings.append(f"tiled {run.replicate[0]} x {run.replicate[1]}, seed {run.seed}")
        parent = _parent(d, str(run.start_from))
        if parent is None:
            return ", ".join([f"from {Path(str(run.start_from)).name}", *reversed(tilings)])
        d = parent
    raise ValueError(f"{run_dir}: run.start_from runs in a circle")


@dataclass
class Realisation:
    """One run: its name, seed, state point (:func:`state_point`), which realisation it is
    (:func:`realisation`) and its analysis summary."""

    name: str
    seed: int
    state: dict[str, Any]
    summary: dict[str, Any]
    realisation: str = ""

    @property
    def regime(self) -> str:
        return str(self.summary.get("regime"))

    @property
    def label(self) -> str:
        """The state point in a few words: theta, A, H and the box."""
        g, c = self.state["geometry"], self.state["contact"]  # a tiled run's is tiled
        size = f"H {g['H']:g}" if g["H"] is not None else f"N {g['N'] or '-'}"
        return (f"theta {self.state['run']['theta']:g}, A {c['A']:g}, {size}, "
                f"{g['Lx']:g} x {g['Ly']:g} d")  # fmt: skip


def load_realisation(run_dir: str | Path) -> Realisation:
    """A run directory's state point and ``analysis/summary.json``."""
    d = Path(run_dir)
    state = state_point(d)
    s = d / "analysis" / "summary.json"
    if not s.exists():
        raise FileNotFoundError(f"{d}: no analysis/summary.json (run 'chuteflow analyze {d}' "
                                "first)")
    seed = from_dict(tomllib.loads((d / "config.toml").read_text())).run.seed
    return Realisation(d.name or str(d), int(seed), state, json.loads(s.read_text()),
                       realisation(d))


def _number(summary: dict[str, Any], key: str) -> float:
    v = lookup(summary, key)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def cochran_q(y: np.ndarray, e: np.ndarray, s: float = 0.0) -> float:
    """Generalised Cochran Q: chi^2 of values ``y`` about their weighted mean with weights
    1 / (e^2 + s^2) (``s`` = 0: each value's own error ``e``)."""
    w = 1.0 / (e**2 + s * s)
    return float((w * (y - (w * y).sum() / w.sum()) ** 2).sum())


def _chi2_interval(dof: int, level: float) -> tuple[float, float]:
    """The chi^2 values above and below which (1 - level) / 2 of its distribution lies."""
    from scipy.stats import chi2 as chi2_dist

    lo, hi = chi2_dist.ppf([(1 + level) / 2, (1 - level) / 2], dof)
    return float(lo), float(hi)


def realisation_sd(y: np.ndarray, e: np.ndarray, level: float = 0.68) -> tuple[float, ...]:
    """The scatter between realisations beyond the quoted errors ``e``: the s at which the
    chi^2 about the weighted mean, each value's variance e^2 + s^2, equals its degrees of
    freedom (Paule and Mandel), and the central ``level`` interval of s where that chi^2 spans
    the chi^2 distribution's (the Q-profile of Viechtbauer 2007); 0 where the quoted errors
    alone account for the scatter. Returns (s, lo, hi) in the number's unit."""
    from scipy.optimize import brentq

    dof = y.size - 1
    big = 10.0 * (float(np.ptp(y)) + float(e.max()))

    def solve(target: float) -> float:
        if cochran_q(y, e) <= target:
            return 0.0
        if cochran_q(y, e, big) > target:
            return math.inf
        return float(brentq(lambda s: cochran_q(y, e, s) - target, 0.0, big, xtol=1e-12 * big))

    lo_q, hi_q = _chi2_interval(dof, level)
    return solve(float(dof)), solve(float(lo_q)), solve(float(hi_q))


def _scatter(y: np.ndarray, e: np.ndarray) -> dict[str, Any]:
    """One group's values of one number with their quoted errors (NaN: none quoted)."""
    ok = np.isfinite(e) & (e > 0)
    out = {"n": int(y.size), "mean": float(y.mean()), "sd": float(y.std(ddof=1)),
           "quoted": float(np.median(e[ok])) if ok.any() else math.nan}
    out["ratio"] = out["sd"] / out["quoted"] if ok.any() else math.nan
    if ok.all():
        out["chi2"] = cochran_q(y, e)
        out["dof"] = int(y.size - 1)
        out["beyond"], out["beyond_lo"], out["beyond_hi"] = realisation_sd(y, e)
    return out


def error_ratio(chi2: float, dof: int, level: float = 0.68) -> dict[str, float]:
    """sqrt(chi^2 / dof), the factor by which quoted errors understate the scatter, with its
    central ``level`` interval from the chi^2 distribution with ``dof`` degrees of freedom,
    and the probability of a chi^2 this large or larger were the errors right."""
    from scipy.stats import chi2 as chi2_dist

    lo, hi = _chi2_interval(dof, level)
    return {"ratio": math.sqrt(chi2 / dof), "ratio_lo": math.sqrt(chi2 / lo),
            "ratio_hi": math.sqrt(chi2 / hi) if hi > 0 else math.inf,
            "p": float(chi2_dist.sf(chi2, dof)), "chi2": chi2, "dof": dof}  # fmt: skip


class Replicates(Analysis):
    """Runs grouped by state point, and for every number with an error the scatter between a
    group's realisations against the quoted errors (module docstring).

    ``include_unsteady``: keep runs the regime rule did not call steady (by default they are
    left out and named in ``left_out``); ``keys``: the numbers to compare (default: every key
    of :data:`ERROR_KEYS`, then :data:`NO_ERROR_KEYS`, which carry none)."""

    groups = result("state point label -> the names of its runs")
    rows = result("per group and number: n, mean, sd (between realisations), quoted (the "
                  "median quoted error: one run's huge error does not rule it), ratio = sd / "
                  "quoted, chi2 and dof about the weighted mean, and beyond (with its 68 % "
                  "interval beyond_lo, beyond_hi): the scatter between realisations that the "
                  "quoted errors do not hold (realisation_sd), to add in quadrature to one "
                  "run's error when it stands for its state point")
    pooled = result("per number over the groups with two or more realisations: chi2, dof, "
                    "ratio = sqrt(chi2 / dof) with its 68 % interval, p")
    left_out = result("names of runs left out, with why: not steady, or the same realisation "
                      "of a state point as a run given before")

    def __init__(self, include_unsteady: bool = False,
                 keys: tuple[str, ...] | None = None) -> None:  # fmt: skip
        unknown = [k for k in keys or () if k not in KEYS]
        if unknown:
            raise ValueError(f"keys: {', '.join(unknown)} not in the results schema "
                             "(chuteflow.results.KEYS)")
        self.include_unsteady = include_unsteady
        self.keys = keys or (*ERROR_KEYS, *NO_ERROR_KEYS)

    def compute(self, runs: list[Realisation]) -> Replicates:
        names = [r.name for r in runs]
        twice = sorted({x for x in names if names.count(x) > 1})
        if twice:
            raise ValueError(f"runs: {', '.join(twice)} given twice")
        self.left_out = {r.name: f"regime {r.regime}" for r in runs
                         if not (self.include_unsteady or r.regime == "steady")}  # fmt: skip
        kept = [r for r in runs if r.name not in self.left_out]
        by_state: dict[str, list[Realisation]] = {}
        seen: dict[tuple[str, str], str] = {}
        for r in kept:
            key = json.dumps(r.state, sort_keys=True)
            first = seen.setdefault((key, r.realisation), r.name)
            if first != r.name:  # a continuation or a copy: the same bed again
                self.left_out[r.name] = f"the same realisation as {first} ({r.realisation})"
                continue
            by_state.setdefault(key, []).append(r)
        groups: dict[str, list[Realisation]] = {}
        for members in by_state.values():
            label = members[0].label
            while label in groups:  # state points alike in these words but not in all
                label += "'"
            groups[label] = sorted(members, key=lambda r: r.seed)
        self.groups = {g: [r.name for r in m] for g, m in groups.items()}
        if not any(len(m) > 1 for m in groups.values()):
            raise ValueError("runs: no two share a state point (runs that differ only in "
                             "run.seed, or in settings that change neither the physics nor "
                             "the averaging: replicates.STATE_SETTINGS)")
        rows, pooled = [], {}
        for key in self.keys:
            ekey = ERROR_KEYS.get(key)
            chi2, dof = 0.0, 0
            for label, members in groups.items():
                if len(members) < 2:
                    continue
                y = np.array([_number(r.summary, key) for r in members])
                e = np.array([_number(r.summary, ekey) if ekey else math.nan
                              for r in members])  # fmt: skip
                ok = np.isfinite(y)
                if ok.sum() < 2:
                    continue
                row = {"group": label, "key": key, "unit": KEYS[key].unit,
                       **_scatter(y[ok], e[ok])}
                rows.append(row)
                if "chi2" in row:
                    chi2, dof = chi2 + row["chi2"], dof + row["dof"]
            if dof:
                pooled[key] = error_ratio(chi2, dof)
        self.rows, self.pooled = rows, pooled
        return self

    def to_dict(self) -> dict[str, Any]:
        return clean({"groups": self.groups, "left_out": self.left_out,
                      "pooled": self.pooled, "rows": self.rows})  # fmt: skip

    def plot(self, ax: Any = None) -> Any:
        """The pooled factor sqrt(chi^2 / dof) per number, with its 68 % interval."""
        ax = self._axis(ax)
        keys = list(self.pooled)
        r = np.array([self.pooled[k]["ratio"] for k in keys])
        lo = np.array([self.pooled[k]["ratio_lo"] for k in keys])
        hi = np.array([self.pooled[k]["ratio_hi"] for k in keys])
        y = np.arange(len(keys))
        ax.errorbar(r, y, xerr=[r - lo, np.minimum(hi, 1e3) - r], fmt="o", ms=4, capsize=2)
        ax.axvline(1.0, color="k", lw=0.8)
        ax.set_xscale("log")
        ax.set_yticks(y, keys, fontsize=6)
        ax.invert_yaxis()
        ax.set_xlabel("scatter between realisations / quoted error, sqrt(chi^2/dof)")
        return ax


def compare_runs(run_dirs: list[str | Path], include_unsteady: bool = False) -> Replicates:
    """:class:`Replicates` over run directories; the runs left out are named on stderr."""
    if len(run_dirs) < 2:
        raise ValueError(f"runs: {len(run_dirs)} given, at least 2 needed (realisations of "
                         "one state point)")
    rep = Replicates(include_unsteady).compute([load_realisation(d) for d in run_dirs])
    for name, why in rep.left_out.items():
        hint = "; --include-unsteady keeps it" if why.startswith("regime") else ""
        print(f"chuteflow replicates: {name} left out ({why}{hint})", file=sys.stderr)
    return rep


def write_replicates(rep: Replicates, outdir: str | Path) -> None:
    """``replicates.json``, ``replicates.csv`` (the rows), ``pooled.csv`` and
    ``replicates.png`` into ``outdir``."""
    from . import figures

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "replicates.json", json.dumps(rep.to_dict(), indent=1))
    write_csv(out / "replicates.csv", rows=rep.rows, fmt=".6g")
    write_csv(out / "pooled.csv", rows=[{"key": k, **v} for k, v in rep.pooled.items()],
              fmt=".6g")
    figures.replicates(rep, out / "replicates.png")
