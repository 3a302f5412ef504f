"""``chuteflow paper``: the sweeps behind the paper's Figs. 2-8, the figures, and a report that
puts our numbers beside the paper's six claims (SPEC §8).

A *plan* per scale lists *studies* (phase, A, theta, H, kn), each a grid of overrides on a common
base. Members shared by studies run once. ``--scale`` chooses:

- ``smoke``: plumbing only (tiny beds, a few hundred steps of flow); minutes, in CI.
- ``laptop``: a 10 x 10 footprint, beds of 18-30 d, each member run until its regime is known
  (at most 400 tau), A scaled so that eq. 11's w/H is that of the paper's H = 300 runs (SPEC §8);
  about 1.5-2 h on 2 cores, resumable.
- ``full``: the paper's sizes (42 000-125 000 grains, 10^7 steps) on a GPU.

Output: DIR/sweep.toml, DIR/sweep.csv, DIR/members/*, DIR/figures/figN_*.png + .csv, DIR/report.md.
"""

from __future__ import annotations

import itertools
import json
import math
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .analysis import Profile, plug_eq11
from .config import ConfigError
from .files import atomic_write_text, write_csv
from .results import lookup
from .sweep import (
    Member,
    Sweep,
    load_sweep,
    make_sweep,
    member_status,
    run_sweep,
    write_ke_panels,
)


@dataclass
class Plan:
    """The sweeps of one scale. ``studies``: name -> {"set": {...}, "grid": {key: [values]},
    "points": [{key: value}, ...], "from": {key: {value: parent_value}}}: the grid's points and
    the listed ones; ``from`` makes the member whose ``key`` is ``value``
    continue the final state of the member of the same study whose ``key`` is ``parent_value``.
    ``ref_theta``: the inclination of the A study; ``theta_A``: the A of the theta series (Fig. 3b);
    ``note``: what was scaled, printed on every figure."""

    scale: str
    base: str
    common: dict[str, Any]
    studies: dict[str, dict[str, Any]]
    ref_theta: float
    theta_A: float
    note: str
    paper_A: dict[float, float] = field(default_factory=dict)  # our A -> the paper's A

    def sweep(self) -> Sweep:
        """One sweep holding every study's members; members with the same configuration (say
        the A study's A = 0 and the kn study's kn = 2e5) run once and carry both labels."""
        from .config import apply_overrides, load

        base = load(None, self.base)
        merged: dict[str, dict[str, Any]] = {}
        short = {"contact.A": "A", "run.theta": "th", "contact.kn": "kn"}
        for study, spec in self.studies.items():
            grid = spec.get("grid", {})
            keys = list(grid)
            ours: dict[str, str] = {}  # this study's members: configuration -> key in merged
            points = [dict(zip(keys, combo, strict=True))
                      for combo in itertools.product(*(grid[k] for k in keys))]  # fmt: skip
            for point in points + list(spec.get("points", [])):
                over = {**self.common, **spec.get("set", {}), **point}
                cfg = apply_overrides(base, over, where=f"paper {self.scale} {study}:")
                same = json.dumps(cfg.model_dump(), sort_keys=True)
                ident, parent, via = same, None, None
                for key, links in spec.get("from", {}).items():
                    if point.get(key) in links:
                        up = apply_overrides(base, {**over, key: links[point[key]]})
                        parent = ours.get(json.dumps(up.model_dump(), sort_keys=True))
                        if parent is None:
                            raise ConfigError(f"paper {self.scale} {study}: {key} = "
                                              f"{point[key]} continues {links[point[key]]}, "
                                              "which must come before it in the grid")
                        ident = f"{same}|from:{parent}"
                        via = f"{short.get(key, key)}{links[point[key]]:g}"
                entry = merged.setdefault(ident, {"set": over, "studies": [], "cfg": cfg,
                                                  "parent": parent, "via": via})  # fmt: skip
                entry["studies"].append(study)
                ours[same] = ident
        # Names from the physics (theta, A, H or N, kn, seed), not from run lengths: a plan
        # that runs longer extends the same members.
        names: dict[str, list[dict[str, Any]]] = {}
        for e in merged.values():
            c = e["cfg"]
            size = f"H{c.geometry.H:g}" if c.geometry.H is not None else f"N{c.geometry.N}"
            kn = "" if c.contact.kn == 2e5 else f"_kn{c.contact.kn:g}"
            e["name"] = f"th{c.run.theta:g}_A{c.contact.A:g}_{size}{kn}_s{c.run.seed}"
            if e["via"]:
                e["name"] += f"_from{e['via']}"
            names.setdefault(e["name"], []).append(e)
        for same in names.values():
            if len(same) > 1:
                for e in same:
                    e["name"] += f"_t{e['cfg'].run.steps * e['cfg'].run.dt:g}"
        for e in merged.values():
            if e["parent"] is not None:
                e["start_from"] = merged[e["parent"]]["name"]
        members = [{k: e[k] for k in ("set", "studies", "name", "start_from") if k in e}
                   for e in merged.values()]  # fmt: skip
        return make_sweep(self.base, members, self.common, where=f"paper {self.scale}")


def _paper_A(lap_A: float) -> float:
    # SPEC §8: w = A (1 - 1/e) / (l sin theta) is proportional to A, so the laptop's A at
    # H = 24, theta = 25 has the w/H of the paper's A = A_lap * (300/24) * sin22/sin25 at H = 300.
    return lap_A * 300.0 / 24.0 * math.sin(math.radians(22)) / math.sin(math.radians(25))


_LAP_A = [0.0, 0.025, 0.05, 0.075, 0.1]

PLANS: dict[str, Plan] = {
    "smoke": Plan(
        scale="smoke", base="quick",
        common={"geometry.Lx": 5.0, "geometry.Ly": 5.0, "geometry.H": 4.0, "run.steps": 2000,
                "run.until": "steps",
                "run.settle_max_time": 1.0, "output.thermo_every": 200,
                "output.checkpoint_every": 1000, "output.dump_every": 0,
                "output.profile_window": 4, "output.lifetime_time": 0.1, "run.seed": 1},
        studies={
            "phase": {"grid": {"run.theta": [20.0, 28.0], "contact.A": [0.0, 0.1]}},
            "A": {"set": {"run.theta": 24.0},
                  "grid": {"contact.A": [0.0, 0.05], "run.seed": [1, 2]}},
            "theta": {"set": {"contact.A": 0.05}, "grid": {"run.theta": [24.0, 26.0]}},
            "H": {"set": {"contact.A": 0.05, "run.theta": 24.0},
                  "grid": {"geometry.H": [4.0, 6.0]}},
            "kn": {"set": {"contact.A": 0.0, "run.theta": 24.0},
                   "grid": {"contact.kn": [1e5, 2e5]}},
        },
        ref_theta=24.0, theta_A=0.05,
        note="smoke: 5x5x4 d beds, 0.2 tau of flow; plumbing only, the numbers mean nothing",
    ),  # fmt: skip
    # Where steady flow exists on a 10 x 10 x 24 d bed, measured (README): at 25 deg A = 0 and
    # A = 0.1 settle after ~290 and ~170 tau of flow; A = 0.15-0.2 flow intermittently; 20 deg
    # stops. Members run until their regime is known (at most 400 tau); A = 0.025 and 0.075
    # continue the steady states of A = 0 and 0.05 (SPEC §5: the phase diagram is from rest).
    "laptop": Plan(
        scale="laptop", base="quick",
        common={"geometry.Lx": 10.0, "geometry.Ly": 10.0, "geometry.H": 24.0,
                "run.theta": 25.0, "run.until": "steady", "run.max_time": 400.0,
                "run.average_time": 50.0, "run.seed": 1, "output.dump_every": 0,
                "output.checkpoint_every": 50_000},
        studies={
            "phase": {"grid": {"run.theta": [20.0, 25.0, 30.0], "contact.A": [0.0, 0.1]}},
            "A": {"grid": {"contact.A": _LAP_A},
                  "points": [{"contact.A": 0.1, "run.seed": 2}],
                  "from": {"contact.A": {0.025: 0.0, 0.075: 0.05}}},
            "theta": {"set": {"contact.A": 0.1}, "grid": {"run.theta": [25.0, 26.0]}},
            "H": {"set": {"contact.A": 0.05}, "grid": {"geometry.H": [18.0, 24.0, 30.0]}},
            "kn": {"set": {"contact.A": 0.0}, "grid": {"contact.kn": [5e4, 2e5, 8e5]}},
        },
        ref_theta=25.0, theta_A=0.1,
        note="laptop: 10x10 d footprint, H = 24 d (18-30), theta = 25 (26), until steady (at "
             "most 400 tau); A scaled by (24/300) sin25/sin22 to keep eq. 11's w/H (SPEC §8)",
        paper_A={a: round(_paper_A(a), 3) for a in _LAP_A},
    ),  # fmt: skip
    "full": Plan(
        scale="full", base="paper-H300",
        common={"engine.device": "cuda", "run.seed": 1},
        studies={
            "phase": {"set": {"geometry.N": 42_000, "run.steps": 2_000_000},
                      "grid": {"run.theta": [18.0, 20.0, 22.0, 24.0, 26.0, 28.0],
                               "contact.A": [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]}},
            "A": {"set": {"run.theta": 22.0},
                  "grid": {"contact.A": [0.0, 0.2, 0.4, 0.6, 0.8, 1.0], "run.seed": [1, 2]}},
            "theta": {"grid": {"run.theta": [22.0, 24.0],
                               "contact.A": [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]}},
            "H": {"set": {"contact.A": 0.6, "run.theta": 22.0},
                  "grid": {"geometry.N": [42_000, 83_000, 125_000]}},
            "kn": {"set": {"contact.A": 0.0, "run.theta": 22.0, "geometry.N": 42_000,
                           "run.dt": 5e-5},
                   "grid": {"contact.kn": [2e4, 5e4, 2e5, 1e6, 2e6]}},
        },
        ref_theta=22.0, theta_A=0.6,
        note="full: the paper's sizes (40x10 d footprint, 42 000-125 000 grains, 10^7 steps)",
    ),  # fmt: skip
}


def plan(scale: str) -> Plan:
    if scale not in PLANS:
        raise ConfigError(f"paper --scale {scale!r}: allowed: {', '.join(PLANS)}")
    return PLANS[scale]


def run_paper(scale: str, outdir: str | Path, plan_only: bool = False,
              **sweep_kw: Any) -> Path:  # fmt: skip
    """Run (or continue) the paper's sweeps at ``scale`` into ``outdir``, then the report."""
    out = Path(outdir)
    pl = plan(scale)
    sw = pl.sweep()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "sweep.toml", sw.to_toml())
    atomic_write_text(out / "paper_scale.txt", scale + "\n")
    if plan_only:
        return out / "sweep.toml"
    run_sweep(sw, out, **sweep_kw)
    return make_report(out, scale)


# --- collecting the members' results ------------------------------------------------------------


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
        if not _fin(o, e, k, ke, kb) or k <= 0 or ke >= k or e >= max(abs(o), 1.0):
            return None
        return o if k >= 0.05 * kb else None

    def omega_err(self, hk: str) -> float | None:
        return self.get("omega_err", hk) if self.omega(hk) is not None else None

    def profile(self) -> Profile | None:
        f = self.dir / "analysis" / "profile_mean.csv"
        if not f.exists():
            return None
        d = np.genfromtxt(f, delimiter=",", names=True)
        n = d.dtype.names or ()
        return Profile(z=d["z"], phi=d["phi"], vx=d["vx"],
                       vx_err=d["vx_err"] if "vx_err" in n else None,
                       tau=d["tau"] if "tau" in n else None,
                       szz=d["szz"] if "szz" in n else None)  # fmt: skip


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


def _study(res: list[Result], name: str) -> list[Result]:
    return [r for r in res if name in r.m.studies and r.s]


def _mean(vals: list[float | None], errs: list[float | None]) -> tuple[float, float, int]:
    """Mean over seeds and its error: the standard error between seeds when there are several,
    else the member's own fit uncertainty (nan when there is none)."""
    v = [(x, e) for x, e in zip(vals, errs, strict=True) if x is not None and math.isfinite(x)]
    if not v:
        return math.nan, math.nan, 0
    x = np.array([a for a, _ in v])
    if len(x) > 1:
        return float(x.mean()), float(x.std(ddof=1) / math.sqrt(len(x))), len(x)
    e = v[0][1]
    return float(x[0]), float(e) if e is not None else math.nan, 1


def _group(rs: list[Result], key, value, err=None) -> list[tuple[float, float, float, int]]:
    """[(x, mean, err, n)] over the distinct values of key(r), averaging seeds."""
    xs = sorted({key(r) for r in rs})
    out = []
    for x in xs:
        sel = [r for r in rs if key(r) == x]
        m, e, n = _mean([value(r) for r in sel], [err(r) if err else None for r in sel])
        out.append((x, m, e, n))
    return out


HEIGHTS = ("h/4", "h/2", "3h/4")


def _omega_members(res: list[Result]) -> list[Result]:
    """The members Fig. 6 and claim (iii) read: the theta study and the A study, each once."""
    theta = _study(res, "theta")
    return theta + [r for r in _study(res, "A") if r not in theta]


# --- figures ------------------------------------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, note: str, rows: list[dict[str, Any]]) -> str:
    fig.text(0.5, 0.005, f"[{note}]", ha="center", va="bottom", fontsize=6.5, color="0.35",
             wrap=True)  # fmt: skip
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(path.with_suffix(".png"), dpi=120)
    _plt().close(fig)
    if rows:
        write_csv(path.with_suffix(".csv"), rows=rows)
    return path.with_suffix(".png").name


REGIME_STYLE = {"no_flow": ("x", "C3", "no flow"), "steady": ("o", "C2", "steady"),
                "unstable": ("^", "C0", "unstable")}  # fmt: skip


def fig2_phase(res: list[Result], path: Path, note: str) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    rows = []
    for reg, (mk, col, lab) in REGIME_STYLE.items():
        sel = [r for r in _study(res, "phase") if r.s.get("regime") == reg]
        ax.scatter([r.theta for r in sel], [r.A for r in sel], marker=mk, c=col, s=60, label=lab)
    for r in _study(res, "phase"):
        rows.append({"theta": r.theta, "A": r.A, "size": r.size, "regime": r.s.get("regime"),
                     "relative_ke_change": r.get("regime_rule", "relative_ke_change_over_window"),
                     "member": r.m.name})  # fmt: skip
    ax.set_xlabel(r"$\theta$ [deg]")
    ax.set_ylabel(r"A [$m g d$]")
    ax.set_title("Fig. 2: phase diagram")
    ax.margins(0.12)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(fig, path, note, rows)


def fig3_profiles(res: list[Result], pl: Plan, path: Path, note: str) -> str:
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(13, 4.5))
    rows: list[dict[str, Any]] = []

    def first_seed(rs: list[Result], key) -> list[Result]:
        out: dict[float, Result] = {}
        for r in sorted(rs, key=lambda r: r.m.config.run.seed):
            out.setdefault(key(r), r)
        return [out[k] for k in sorted(out)]

    sets = (
        ("a", [r for r in _study(res, "A") if r.theta == pl.ref_theta], lambda r: r.A, "A"),
        ("b", [r for r in _study(res, "theta") if r.A == pl.theta_A], lambda r: r.theta,
         r"$\theta$"),
        ("c", _study(res, "H"), lambda r: r.size, "H"),
    )  # fmt: skip
    for i, (tag, rs, key, lab) in enumerate(sets):
        for r in first_seed(rs, key):
            p = r.profile()
            if p is None:
                continue
            h = r.s.get("surface_height") or float(p.z.max())
            z = (h - p.z) if tag == "c" else p.z
            ok = p.z <= h + 0.5
            ax[i].plot(p.vx[ok], z[ok], "-o", ms=2, label=f"{lab} = {key(r):g}")
            rows += [{"panel": tag, "member": r.m.name, "value": key(r), "z": float(a),
                      "vx": float(b)} for a, b in zip(z[ok], p.vx[ok], strict=True)]  # fmt: skip
        ax[i].set_xlabel(r"$v_x$ [$\sqrt{gd}$]")
        ax[i].set_ylabel("depth below surface [d]" if tag == "c" else "z above base [d]")
        if tag == "c":
            ax[i].invert_yaxis()
        ax[i].legend(fontsize=7)
    ax[0].set_title(rf"Fig. 3a: A series, $\theta$ = {pl.ref_theta:g}")
    ax[1].set_title(f"Fig. 3b: theta series, A = {pl.theta_A:g}")
    ax[2].set_title("Fig. 3c: H series against depth")
    return _save(fig, path, note, rows)


def _w_points(res: list[Result], pl: Plan) -> list[tuple[float, float, float, int]]:
    rs = [r for r in _study(res, "A") if r.theta == pl.ref_theta]
    return _group(rs, lambda r: r.A, lambda r: r.get("plug_thickness"),
                  lambda r: r.get("plug_thickness_err"))  # fmt: skip


def fig4_plug(res: list[Result], pl: Plan, path: Path, note: str) -> str:
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4.5))
    pts = _w_points(res, pl)
    rows = []
    if pts:
        x = np.array([p[0] for p in pts])
        l = _study(res, "A")[0].m.config.contact.l
        ax[0].errorbar(x, [p[1] for p in pts], yerr=[p[2] for p in pts], fmt="o", capsize=3,
                       label="measured (mean over seeds)")  # fmt: skip
        xx = np.linspace(0, x.max() * 1.05, 50)
        ax[0].plot(xx, [plug_eq11(a, l, pl.ref_theta) for a in xx], "k--", label="eq. 11")
        rows = [{"A": a, "w": m, "w_err": e, "n_seeds": n, "w_eq11": plug_eq11(a, l, pl.ref_theta)}
                for a, m, e, n in pts]  # fmt: skip
    ax[0].set_xlabel(r"A [$m g d$]")
    ax[0].set_ylabel("plug thickness w [d]")
    ax[0].set_title(rf"Fig. 4a: w against A, $\theta$ = {pl.ref_theta:g}")
    ax[0].legend(fontsize=8)
    cand = [r for r in _study(res, "A") if r.theta == pl.ref_theta]
    if cand:
        r = max(cand, key=lambda r: (r.A, -r.m.config.run.seed))
        p = r.profile()
        if p is not None:
            ax[1].plot(p.phi, p.z, "-o", ms=2, label=f"A = {r.A:g}")
            h, w = r.s.get("surface_height"), r.s.get("plug_thickness")
            if h is not None and w is not None:
                ax[1].axhline(h - w, color="r", ls="--", lw=1, label="plug boundary")
                ax[1].axhline(h, color="k", ls=":", lw=1, label="surface")
        ax[1].set_xlim(0.3, 0.7)
    ax[1].set_xlabel(r"$\phi$")
    ax[1].set_ylabel("z above base [d]")
    ax[1].set_title("Fig. 4b: volume fraction at the plug")
    ax[1].legend(fontsize=8)
    return _save(fig, path, note, rows)


def fig5_fits(res: list[Result], pl: Plan, path: Path, note: str) -> str | None:
    from . import figures
    from .analyze import summarize

    cand = [r for r in _study(res, "A") if r.theta == pl.ref_theta]
    if not cand:
        return None
    r = max(cand, key=lambda r: (r.A, -r.m.config.run.seed))
    p = r.profile()
    if p is None:
        return None
    c = r.m.config.contact
    s, objs = summarize(p, r.theta, c.A, c.l)
    figures.fits(p, s, objs, path.with_suffix(".png"),
                 title=f"Fig. 5: A = {c.A:g}, theta = {r.theta:g} ({r.m.name})\n"
                 + textwrap.fill(f"[{note}]", 120))  # fmt: skip
    cols = {"z": p.z, "vx": p.vx, "phi": p.phi}
    atomic_write_text(path.with_suffix(".csv"), "z,vx,phi\n" + "\n".join(
        f"{a:.6g},{b:.6g},{d:.6g}" for a, b, d in zip(*cols.values(), strict=True)) + "\n")
    return path.with_suffix(".png").name


def fig6_omega(res: list[Result], pl: Plan, path: Path, note: str) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    rows = []
    rs = _omega_members(res)
    thetas = sorted({r.theta for r in rs})
    for j, th in enumerate(thetas):
        sel = [r for r in rs if r.theta == th]
        for k, (hk, mk) in enumerate(zip(HEIGHTS, ("D", "s", "^"), strict=True)):
            pts = _group(sel, lambda r: r.A, lambda r, hk=hk: r.omega(hk),
                         lambda r, hk=hk: r.omega_err(hk))  # fmt: skip
            ax.errorbar([p[0] for p in pts], [p[1] for p in pts], yerr=[p[2] for p in pts],
                        fmt=mk, mfc=f"C{k}" if j == 0 else "none", mec=f"C{k}", ecolor=f"C{k}",
                        capsize=2, label=rf"$\theta$={th:g}, z={hk}")  # fmt: skip
            rows += [{"theta": th, "height": hk, "A": a, "omega": m, "omega_err": e, "n": n}
                     for a, m, e, n in pts]  # fmt: skip
    ax.set_xlabel(r"A [$m g d$]")
    ax.set_ylabel(r"$\Omega = \beta / (\kappa \dot\gamma)$")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_title("Fig. 6: Omega against A (closed: lower theta, open: higher)")
    ax.legend(fontsize=6, ncol=2)
    return _save(fig, path, note, rows)


def fig7_kn(res: list[Result], path: Path, note: str) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    rows = []
    for k, (hk, mk) in enumerate(zip(HEIGHTS, ("D", "s", "^"), strict=True)):
        pts = _group(_study(res, "kn"), lambda r: r.kn, lambda r, hk=hk: r.omega(hk),
                     lambda r, hk=hk: r.omega_err(hk))  # fmt: skip
        ax.errorbar([p[0] for p in pts], [p[1] for p in pts], yerr=[p[2] for p in pts], fmt=mk,
                    color=f"C{k}", capsize=2, label=f"z = {hk}")  # fmt: skip
        rows += [{"height": hk, "kn": a, "omega": m, "omega_err": e} for a, m, e, _ in pts]
    ax.set_xscale("log")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_xlabel(r"$k_n$ [$m g / d$]")
    ax.set_ylabel(r"$\Omega$")
    ax.set_title("Fig. 7: Omega against kn, A = 0")
    ax.legend(fontsize=8)
    return _save(fig, path, note, rows)


def _lifetime_hist(rs: list[Result]) -> tuple[np.ndarray, np.ndarray] | None:
    """Summed histogram (0.01 tau bins) over the members, or None."""
    total: dict[float, float] = {}
    for r in rs:
        f = r.dir / "analysis" / "contact_lifetimes_hist.csv"
        if not f.exists():
            continue
        d = np.loadtxt(f, delimiter=",", skiprows=1, ndmin=2)
        for lo, _hi, c in d:
            total[round(lo, 4)] = total.get(round(lo, 4), 0.0) + c
    if not total:
        return None
    lo = np.array(sorted(total))
    return lo, np.array([total[x] for x in lo])


def fig8_lifetimes(res: list[Result], pl: Plan, path: Path, note: str) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    rs = [r for r in _study(res, "A") if r.theta == pl.ref_theta]
    rows = []
    if rs:
        for a, col in ((min(r.A for r in rs), "k"), (max(r.A for r in rs), "0.55")):
            h = _lifetime_hist([r for r in rs if r.A == a])
            if h is None:
                continue
            lo, c = h
            p = c / c.sum()
            # Drawn in 0.05 tau bins (the data file keeps 0.01 tau); the paper removes the first
            # (0-0.01 tau) bin, which here is left out of the first drawn bin.
            keep = lo > 0.005
            lo5 = np.floor(lo[keep] / 0.05 + 1e-9) * 0.05
            edges = np.unique(lo5)
            p5 = np.array([p[keep][lo5 == e].sum() for e in edges])
            ax.step(edges, p5, where="post", color=col, label=f"A = {a:g}")
            rows += [{"A": a, "t_lo": float(x), "count": float(y), "fraction": float(z)}
                     for x, y, z in zip(lo, c, p, strict=True)]  # fmt: skip
    ax.axvline(0.3, color="r", ls="--", lw=1)
    ax.set_yscale("log")
    ax.set_xlabel(r"contact duration [$\tau$]")
    ax.set_ylabel("fraction of contacts per 0.05 tau bin")
    ax.set_title(rf"Fig. 8: contact lifetimes, $\theta$ = {pl.ref_theta:g}")
    ax.legend(fontsize=8)
    return _save(fig, path, note, rows)


# --- the claims ---------------------------------------------------------------------------------


def _spearman(x: list[float], y: list[float]) -> float:
    if len(x) < 2:
        return math.nan
    from scipy.stats import spearmanr

    r = spearmanr(x, y).statistic
    return float(r) if r is not None and math.isfinite(r) else math.nan


def _fin(*v: float | None) -> bool:
    return all(x is not None and math.isfinite(x) for x in v)


#: How many standard errors make a difference significant in the claims.
SIGNIFICANT = 2.0
#: Flow time a member of this project's sizes needs to be steady from rest (SPEC §9, README).
STEADY_FLOW_TIME = 600.0
#: Grain-steps per second: 2 CPU cores (the quick job measured 14-15 M with its sampling, the
#: bare engine 22-25 M; rounded down for smaller beds) and one GPU (an estimate until
#: benchmarks/gpu_check.sh measures it on a GPU).
RATE_CPU, RATE_GPU_ESTIMATE = 1.0e7, 1.0e9


def what_it_takes(rs: list[Result]) -> str:
    """What would make a study's claim decidable: its members run to steady flow."""
    if not rs:
        return "no members of this study finished"
    gs = sum(r.m.config.geometry.n_flowing() * STEADY_FLOW_TIME / r.m.config.run.dt
             for r in rs)  # fmt: skip
    full = 125_000 * 1e7  # one paper-H300 member, 10^7 steps
    return (f"{len(rs)} members to ~{STEADY_FLOW_TIME:g} tau is {gs:.2g} grain-steps, "
            f"~{gs / RATE_CPU / 3600:.1f} h on 2 cores; at the paper's size one H = 300 member "
            f"(1.25e12 grain-steps) is ~{full / RATE_GPU_ESTIMATE / 60:.0f} GPU-minutes at an "
            f"estimated {RATE_GPU_ESTIMATE:.0e} grain-steps/s (an estimate, not a measurement)")


def claims(res: list[Result], pl: Plan) -> list[dict[str, str]]:
    """The six claims of the issue, each with a verdict (held / not held / inconclusive), the
    numbers behind it and the steady members it rests on. Claims (i)-(v) read steady members
    only (a plug or a fit on a flow still accelerating describes a transient); (vi), the phase
    diagram, reads every regime."""
    every = res
    res = [r for r in every if r.steady]
    out = _claims_i_to_v(res, pl)
    for c, study in zip(out, (["A"], ["H"], ["A", "theta"], ["kn"], ["A"]), strict=True):
        rs = [r for r in every if r.s and any(x in r.m.studies for x in study)]
        n_st = sum(r.steady for r in rs)
        c["steady_members"] = f"{n_st} of {len(rs)}"
        if c["verdict"] == "inconclusive" and n_st < len(rs):
            c["numbers"] += (f"; rests on {n_st} steady of {len(rs)} members; to decide it: "
                             + what_it_takes([r for r in rs if not r.steady]))  # fmt: skip
    out.append(_claim_vi(every))
    out[-1]["steady_members"] = f"{sum(r.steady for r in _study(every, 'phase'))} of " \
        f"{len(_study(every, 'phase'))} (every regime counts here)"
    return out


def _claims_i_to_v(res: list[Result], pl: Plan) -> list[dict[str, str]]:
    out = []
    # (i) w grows linearly with A and stays below eq. 11.
    pts = [p for p in _w_points(res, pl) if p[0] > 0 and _fin(p[1])]
    l = _study(res, "A")[0].m.config.contact.l if _study(res, "A") else 0.01
    if len(pts) >= 2:
        x = np.array([p[0] for p in pts])
        y = np.array([p[1] for p in pts])
        e = np.array([p[2] if _fin(p[2]) and p[2] > 0 else max(0.5, 0.1 * abs(p[1]))
                      for p in pts])  # fmt: skip
        cf, cov = np.polyfit(np.r_[0.0, x], np.r_[0.0, y], 1, w=np.r_[1.0, 1 / e], cov="unscaled")
        slope, serr = float(cf[0]), float(math.sqrt(cov[0, 0]))
        eq = [plug_eq11(a, l, pl.ref_theta) for a in x]
        below = all(m <= q + 2 * s for m, q, s in zip(y, eq, e, strict=True))
        ratio = ", ".join(f"A={a:g}: w={m:.1f}+-{s:.1f} d vs eq.11 {q:.1f} d"
                          for a, m, s, q in zip(x, y, e, eq, strict=True))  # fmt: skip
        held = slope > 2 * serr and below
        out.append({"claim": "(i) w grows linearly with A and stays below eq. 11",
                    "verdict": "held" if held else "not held",
                    "numbers": f"slope dw/dA = {slope:.0f} +- {serr:.0f} d (eq. 11: "
                               f"{plug_eq11(1.0, l, pl.ref_theta):.0f}); {ratio}"})  # fmt: skip
    else:
        out.append({"claim": "(i) w grows linearly with A and stays below eq. 11",
                    "verdict": "inconclusive",
                    "numbers": f"only {len(pts)} cohesive member(s) with a plug"})
    # (ii) w does not depend on H.
    hp = [p for p in _group(_study(res, "H"), lambda r: r.size,
                            lambda r: r.get("plug_thickness"),
                            lambda r: r.get("plug_thickness_err")) if _fin(p[1])]  # fmt: skip
    if len(hp) >= 2:
        y = np.array([p[1] for p in hp])
        e = np.array([p[2] if _fin(p[2]) and p[2] > 0 else max(0.5, 0.1 * abs(p[1])) for p in hp])
        mean = float(np.sum(y / e**2) / np.sum(1 / e**2))
        chi2 = float(np.sum((y - mean) ** 2 / e**2))
        from scipy.stats import chi2 as chi2_dist

        pval = float(chi2_dist.sf(chi2, len(y) - 1))
        out.append({"claim": "(ii) w does not depend on H", "verdict":
                    "held" if pval > 0.05 else "not held",
                    "numbers": "; ".join(f"H={p[0]:g}: w={p[1]:.1f}+-{p[2]:.1f} d" for p in hp)
                    + f"; chi2 = {chi2:.1f} for {len(y) - 1} dof, p = {pval:.2g}"})  # fmt: skip
    else:
        out.append({"claim": "(ii) w does not depend on H", "verdict": "inconclusive",
                    "numbers": f"{len(hp)} bed height(s) with a plug"})
    # (iii) Omega grows with A and with height, falls with theta.
    rs = _omega_members(res)
    thetas = sorted({r.theta for r in rs})
    with_a, with_h, with_th = [], [], []
    for th in thetas:
        for hk in HEIGHTS:
            pts = [p for p in _group([r for r in rs if r.theta == th], lambda r: r.A,
                                     lambda r, hk=hk: r.omega(hk)) if _fin(p[1])]
            if len(pts) >= 2:
                with_a.append(_spearman([p[0] for p in pts], [p[1] for p in pts]))
    for r in rs:
        o = [r.omega(hk) for hk in HEIGHTS]
        if _fin(*o):
            with_h.append(o[0] < o[1] < o[2])
    for a in sorted({r.A for r in rs}):
        for hk in HEIGHTS:
            pts = [p for p in _group([r for r in rs if r.A == a], lambda r: r.theta,
                                     lambda r, hk=hk: r.omega(hk)) if _fin(p[1])]
            if len(pts) >= 2:
                with_th.append(pts[-1][1] < pts[0][1])
    parts = []
    ok = []
    if with_a:
        f = float(np.mean([w > 0 for w in with_a if math.isfinite(w)] or [0]))
        parts.append(f"Omega rises with A in {100 * f:.0f} % of the {len(with_a)} (theta, height) "
                     f"series (Spearman rho: {', '.join(f'{w:.2f}' for w in with_a)})")
        ok.append(f >= 0.75)
    if with_h:
        f = float(np.mean(with_h))
        parts.append(f"Omega(h/4) < Omega(h/2) < Omega(3h/4) in {sum(with_h)} of {len(with_h)} "
                     "members")
        ok.append(f >= 0.75)
    if with_th:
        f = float(np.mean(with_th))
        parts.append(f"Omega lower at the steeper theta in {sum(with_th)} of {len(with_th)} "
                     "(A, height) pairs")
        ok.append(f >= 0.75)
    for got, what in ((with_a, "A"), (with_h, "height"), (with_th, "theta")):
        if not got:
            parts.append(f"no determined Omega values to compare in {what}")
    verdict = ("inconclusive" if not ok else "held" if all(ok) and len(ok) == 3 else
               "partly held" if any(ok) else "not held")  # fmt: skip
    out.append({"claim": "(iii) Omega grows with A and with height in the flowing layer, and "
                         "falls with theta", "verdict": verdict,
                "numbers": "; ".join(parts) or "no Omega values"})  # fmt: skip
    # (iv) Omega falls with kn at A = 0.
    kp = [p for p in _group(_study(res, "kn"), lambda r: r.kn, lambda r: r.omega("h/2"),
                            lambda r: r.omega_err("h/2")) if _fin(p[1])]  # fmt: skip
    if len(kp) >= 2:
        rho = _spearman([p[0] for p in kp], [p[1] for p in kp])
        err = [p[2] if _fin(p[2]) else math.inf for p in kp]
        # A fall counts only where it is larger than its errors (SIGNIFICANT sigma): Omega at
        # the bound 0 (no linear term, Bagnold) at every kn shows no dependence on kn.
        fall = kp[0][1] - kp[-1][1] > SIGNIFICANT * math.hypot(err[0], err[-1])
        zero = all(abs(p[1]) <= SIGNIFICANT * e for p, e in zip(kp, err, strict=True))
        out.append({"claim": "(iv) Omega falls with kn at A = 0",
                    "verdict": "held" if rho < 0 and fall else "not held",
                    "numbers": "; ".join(f"kn={p[0]:.3g}: Omega(h/2)={p[1]:.2g} +- {e:.2g}"
                                         for p, e in zip(kp, err, strict=True))
                    + f"; Spearman rho = {rho:.2f}"
                    + (f"; Omega is 0 within {SIGNIFICANT:g} sigma at every kn: the fit "
                       "finds no linear term at A = 0 (Bagnold scaling holds)" if zero
                       else "")})  # fmt: skip
    else:
        out.append({"claim": "(iv) Omega falls with kn at A = 0", "verdict": "inconclusive",
                    "numbers": f"{len(kp)} stiffness(es) with an Omega"})
    # (v) More contacts longer than 0.3 tau at strong cohesion than at A = 0.
    la = [r for r in _study(res, "A") if r.theta == pl.ref_theta]
    if la and len({r.A for r in la}) >= 2:
        lo_a, hi_a = min(r.A for r in la), max(r.A for r in la)
        key = ("contact_lifetimes", "fraction_longer_than_0.3tau")

        def frac(a):
            return _mean([r.get(*key) for r in la if r.A == a], [None] * sum(r.A == a for r in la))

        f0, f1 = frac(lo_a), frac(hi_a)
        e = math.hypot(f0[1] if _fin(f0[1]) else 0.0, f1[1] if _fin(f1[1]) else 0.0)
        held = _fin(f0[0], f1[0]) and f1[0] > f0[0] + SIGNIFICANT * e
        out.append({"claim": "(v) more contacts longer than 0.3 tau with cohesion than at A = 0",
                    "verdict": "held" if held else ("inconclusive" if not _fin(f0[0], f1[0])
                                                    else "not held"),
                    "numbers": f"fraction > 0.3 tau: A={lo_a:g}: {_pm(*f0[:2])}; "
                               f"A={hi_a:g}: {_pm(*f1[:2])} "
                               f"(ratio {f1[0] / f0[0] if f0[0] else math.inf:.2g})"})  # fmt: skip
    else:
        out.append({"claim": "(v) more contacts longer than 0.3 tau with cohesion than at A = 0",
                    "verdict": "inconclusive", "numbers": "no lifetime data"})
    return out


def _pm(value: float, err: float) -> str:
    return f"{value:.4g} +- {err:.2g}" if _fin(err) else f"{value:.4g} (one member)"


def _claim_vi(res: list[Result]) -> dict[str, str]:
    """(vi) Where the no-flow / steady / unstable boundaries lie (every regime counts)."""
    ph = _study(res, "phase")
    rank = {"no_flow": 0, "steady": 1, "unstable": 2}
    grid = {(r.theta, r.A): r.s.get("regime") for r in ph if r.s.get("regime") in rank}
    if grid:
        ths, As = sorted({k[0] for k in grid}), sorted({k[1] for k in grid})
        mono = True
        for th in ths:
            seq = [rank[grid[(th, a)]] for a in As if (th, a) in grid]
            mono &= all(b <= a for a, b in itertools.pairwise(seq))
        for a in As:
            seq = [rank[grid[(th, a)]] for th in ths if (th, a) in grid]
            mono &= all(b >= a for a, b in itertools.pairwise(seq))
        table = "; ".join(f"theta={th:g}: " + ", ".join(f"A={a:g} {grid.get((th, a), '-')}"
                                                       for a in As) for th in ths)  # fmt: skip
        seen = sorted({grid[k] for k in grid}, key=rank.get)
        return {"claim": "(vi) no flow at small theta / large A, unstable at large theta / "
                         "small A, steady between",
                "verdict": ("inconclusive" if len(seen) < 2 else
                            "held" if mono and len(seen) == 3 else
                            "partly held" if mono else "not held"),
                "numbers": f"regimes seen: {', '.join(seen)}; ordering "
                           f"{'monotone' if mono else 'not monotone'} in theta and A; "
                           + table}  # fmt: skip
    return {"claim": "(vi) phase boundaries", "verdict": "inconclusive",
            "numbers": "no phase-diagram members finished"}


def _flow_time(r: Result) -> float:
    """Tau of flow the member ran: to its verdict with run.until = 'steady', else run.steps."""
    t = r.get("until", "flow_time")
    return float(t) if t is not None else r.m.config.run.steps * r.m.config.run.dt


def _verdict_change(r: Result) -> tuple[float | None, float | None, bool]:
    """(relative KE change over the averaging window, its error, settled): with run.until =
    'steady' from halt.json (the window is the span judged and the lifetimes' span after it;
    settled is the verdict's), else from the analysis window."""
    if r.get("until", "relative_ke_change") is not None:
        return (r.get("until", "relative_ke_change"), r.get("until", "relative_ke_change_err"),
                bool(r.get("until", "settled")))  # fmt: skip
    return (r.get("regime_rule", "relative_ke_change_over_window"),
            r.get("regime_rule", "relative_ke_change_err"),
            bool(r.get("regime_rule", "settled")))  # fmt: skip


def _steadiness(rs: list[Result]) -> str:
    if not rs:
        return "no finished members"
    regs: dict[str, int] = {}
    for r in rs:
        regs[r.s.get("regime") or "?"] = regs.get(r.s.get("regime") or "?", 0) + 1
    flowing = [r for r in rs if r.s.get("regime") != "no_flow"]
    ch = [_verdict_change(r)[0] for r in flowing]
    ch = [c for c in ch if c is not None]
    t = [_flow_time(r) for r in rs]
    until = [r for r in flowing if r.m.config.run.until == "steady"]
    span = (f"; the KE of the flowing ones changed by {100 * min(ch):+.1f} to "
            f"{100 * max(ch):+.1f} % over their averaging windows") if ch else ""  # fmt: skip
    if until:
        settled = sum(_verdict_change(r)[2] for r in until)
        capped = sum(bool(r.get("until", "max_time_reached")) for r in until)
        span += (f"; run until steady: {settled} of {len(until)} settled (|change| + 2 err <= "
                 f"tol), {capped} stopped at max_time and judged by the end-of-run rule")
    return (f"{len(rs)} members, {min(t):.0f}-{max(t):.0f} tau of flow, regimes "
            + ", ".join(f"{k} {v}" for k, v in sorted(regs.items())) + span)


def context(res: list[Result], pl: Plan) -> list[str]:
    """Why each claim came out as it did at this scale: how steady the runs were, how w was
    measured, how many Omega values the fits determined, how the lifetimes were sampled."""
    a_rs = [r for r in _study(res, "A") if r.theta == pl.ref_theta]
    h_rs = _study(res, "H")
    def plug(rs: list[Result]) -> str:
        meth = [r.s.get("plug_method") for r in rs]
        sig = [(r.get("plug_density", "significance"), r.get("plug_density", "jump")) for r in rs]
        sig = [(s_, j) for s_, j in sig if s_ is not None and j is not None]
        dens = (f"; the top layer denser than the layer below at 3 sigma in "
                f"{sum(s_ > 3 for s_, _ in sig)} of {len(sig)}, jumps "
                f"{min(j for _, j in sig):+.4f} to {max(j for _, j in sig):+.4f} in phi (the "
                "paper's plug: ~4 %, about +0.023)") if sig else ""  # fmt: skip
        return (f"w from the shear-rate criterion in {meth.count('shear_rate')} of {len(meth)} "
                "members (the volume-fraction step was resolved in "
                f"{meth.count('volume_fraction_step')}){dens}")  # fmt: skip

    w0 = [r.get("plug_thickness") for r in a_rs if r.A == 0 and r.get("plug_thickness")]
    zero = (f"; the A = 0 members show a low-shear top layer of {np.mean(w0):.1f} d too (a flow "
            "started from rest mobilises its top last)") if w0 else ""  # fmt: skip
    om_rs = _omega_members(res)

    def n_om(rs):
        tot = sum(1 for r in rs for h in HEIGHTS if r.get("omega", h) is not None)
        ok = sum(1 for r in rs for h in HEIGHTS if r.omega(h) is not None)
        return f"Omega determined by the fit in {ok} of {tot} (member, height) cases"

    lt = [int(r.get("contact_lifetimes", "n_closed") or 0) for r in a_rs]
    o = a_rs[0].m.config.output if a_rs else None
    when = ("the run.lifetime_time after the steady verdict (or the last one before max_time)"
            if a_rs and a_rs[0].m.config.run.until == "steady" else "the last lifetime_time")
    lts = (f"contacts (centres within 1.01 d) sampled every {o.lifetime_every} steps over "
           f"{o.lifetime_time:g} tau, {when}, in the slab 20-40 % of the bed; closed contacts "
           f"per member {min(lt)}-{max(lt)}") if o and lt else "no lifetime data"  # fmt: skip
    ph = _study(res, "phase")
    return [
        f"A study: {_steadiness(a_rs)}. {plug(a_rs)}{zero}.",
        f"H study: {_steadiness(h_rs)}. {plug(h_rs)}.",
        f"A and theta studies: {_steadiness(om_rs)}. {n_om(om_rs)}"
        + ("; a developing flow's profile is not the steady constitutive one, so Omega of a "
           "member not steady describes a transient." if any(not r.steady for r in om_rs)
           else "."),
        f"kn study: {_steadiness(_study(res, 'kn'))}. {n_om(_study(res, 'kn'))}.",
        f"{lts}.",
        f"phase study, from rest: {_steadiness(ph)}; "
        + ("each member ran until its regime was known: no_flow once the KE per grain fell "
           "below 1e-4, steady once flat at 2 sigma over average_time, unstable when plainly "
           "running away (`analysis.RUNAWAY_RULE`) or still accelerating at max_time."
           if ph and all(r.m.config.run.until == "steady" for r in ph) else
           "the regime rule reads the kinetic energy over the last 30 % of the run, so a short "
           "run calls a slowly accelerating flow unstable and a slowly decaying one no flow."),
    ]


# --- the report ---------------------------------------------------------------------------------


def _ke_change(r: Result) -> str:
    """The KE change over the averaging window, with its error; * where the run was judged
    settled (2 sigma)."""
    c, e, settled = _verdict_change(r)
    if c is None:
        return ""
    return f"{c:+.3f}" + (f" +- {e:.3f}" if e is not None else "") + ("*" if settled else "")


def make_report(outdir: str | Path, scale: str | None = None, command: str | None = None,
                reanalyze: bool = False) -> Path:  # fmt: skip
    """Figures and report.md from what the sweep has finished (pending members are listed).
    ``reanalyze`` runs ``chuteflow analyze`` on every finished member first (after a change to
    the analysis; the runs themselves are not touched)."""
    out = Path(outdir)
    if scale is None:
        f = out / "paper_scale.txt"
        scale = f.read_text().strip() if f.exists() else "laptop"
    pl = plan(scale)
    if reanalyze:
        from .analyze import analyze_run

        for m in load_sweep(out / "sweep.toml").members:
            d = out / "members" / m.name
            if member_status(d).get("status") == "done":
                analyze_run(d)
    _, res = collect(out)
    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    note = pl.note
    figs = [
        fig2_phase(res, figdir / "fig2_phase_diagram", note),
        fig3_profiles(res, pl, figdir / "fig3_velocity_profiles", note),
        fig4_plug(res, pl, figdir / "fig4_plug_thickness", note),
        fig5_fits(res, pl, figdir / "fig5_bagnold_fits", note),
        fig6_omega(res, pl, figdir / "fig6_omega_vs_A", note),
        fig7_kn(res, figdir / "fig7_omega_vs_kn", note),
        fig8_lifetimes(res, pl, figdir / "fig8_contact_lifetimes", note),
    ]
    ke = write_ke_panels(load_sweep(out / "sweep.toml"), out, figdir / "ke_panels")
    figs.append(ke.name if ke else None)
    cl = claims(res, pl)
    for c, why in zip(cl, context(res, pl), strict=True):
        c["context"] = why
    atomic_write_text(out / "claims.json", json.dumps(cl, indent=1))
    n_done = sum(r.status == "done" for r in res)
    lines = [
        f"# chuteflow paper report — scale `{scale}`",
        "",
        f"Made {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by "
        f"`{command or f'chuteflow paper --scale {scale} -o {outdir}'}`; {n_done} of {len(res)} "
        "members done"
        f" ({sum(r.status == 'failed' for r in res)} failed, "
        f"{sum(r.status not in ('done', 'failed') for r in res)} pending).",
        "",
        f"Scale: {note}.",
        "",
        "## The paper's claims and what these runs say",
        "",
        "| claim | verdict | our numbers |",
        "|---|---|---|",
    ]
    lines += [f"| {c['claim']} | **{c['verdict']}** | {c['numbers']} |" for c in cl]
    lines += ["", "Steady members each claim rests on: "
              + "; ".join(f"{c['claim'].split(')')[0]}) {c.get('steady_members', '?')}"
                          for c in cl), "", "Why, at this scale:", ""]
    lines += [f"- {c['claim'].split(')')[0]}) {c['context']}" for c in cl]
    lines += ["", "How steady the runs were (SPEC §9): the regime rule and the relative change of "
              "the kinetic energy over each member's averaging window (with run.until = "
              "'steady', the last run.average_time, judged as the run went; otherwise the final "
              "30 % of the run); `unstable` means still accelerating when the run ended. "
              "A * after the KE change marks a member judged settled at 2 sigma over the last "
              "average_time (|change| + 2 err <= tol, what run.until = 'steady' waits for; the "
              "change shown is over the whole window, lifetimes' span included); a member "
              "stopped at max_time is "
              "judged by the end-of-run rule (steady if |change| <= tol). "
              "Claims (i)-(v) read steady members only; the column `from` says which members "
              "continued another member's final state (`rest`: poured and settled). "
              "`ke_panels.png` shows every member's KE with its window.", "",
              "Omega enters the figures and claims only where the modified-Bagnold fit "
              "determined it (kappa known to better than 100 % and at least 5 % of the Bagnold "
              "fit's kappa, Omega's error below max(|Omega|, 1)); the members table lists every "
              "fitted value.",
              "", "## Figures", ""]  # fmt: skip
    lines += [f"![{f}](figures/{f})" for f in figs if f]
    lines += ["", "## Members", "",
              "| member | studies | theta | A | H or N | kn | seed | from | status | regime | "
              "flow [tau] | KE change | w [d] | eq. 11 [d] | Omega h/4, h/2, 3h/4 | > 0.3 tau |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip

    def f3(v: float | None, fmt: str = ".3g") -> str:
        return "" if v is None else format(v, fmt)

    for r in res:
        c = r.m.config
        om = ", ".join(f3(r.get("omega", h)) for h in HEIGHTS) if r.s else ""
        w = (f"{f3(r.get('plug_thickness'), '.1f')} +- {f3(r.get('plug_thickness_err'), '.1f')}"
             if r.get("plug_thickness") is not None else "")  # fmt: skip
        lines.append(
            f"| {r.m.name} | {' '.join(r.m.studies)} | {c.run.theta:g} | {c.contact.A:g} | "
            f"{r.size:g} | {c.contact.kn:g} | {c.run.seed} | {r.m.start_from or 'rest'} | "
            f"{r.status} | {r.s.get('regime', '')} | {f3(r.get('until', 'flow_time'), '.0f')} | "
            f"{_ke_change(r)} | {w} | "
            f"{f3(r.get('plug_thickness_eq11'), '.1f')} | {om} | "
            f"{f3(r.get('contact_lifetimes', 'fraction_longer_than_0.3tau'), '.3g')} |"
        )
    if pl.paper_A:
        lines += ["", "A at this scale and the paper's A it stands for: "
                  + ", ".join(f"{a:g} ~ {b:g}" for a, b in pl.paper_A.items())]
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    return out / "report.md"
