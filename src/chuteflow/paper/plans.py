"""The plans of ``chuteflow paper``: per scale, the studies (phase, A, theta, H, kn) as grids of
overrides on a common base, merged into one sweep (``sweeps/paper-*.toml`` are their output,
``chuteflow paper --plan-only``)."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field
from typing import Any

from ..config import ConfigError
from ..sweep import Sweep, make_sweep


@dataclass
class Plan:
    """The sweeps of one scale. ``studies``: name -> {"set": {...}, "grid": {key: [values]},
    "points": [{key: value}, ...], "from": {key: {value: parent_value}}}: the grid's points and
    the listed ones; ``from`` makes the member whose ``key`` is ``value``
    continue the final state of the member of the same study whose ``key`` is ``parent_value``.
    A listed point may carry its own ``"from": {key: parent_value}``: it continues the member,
    of this study or an earlier one, that differs from it only there.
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
        from ..config import apply_overrides, load

        base = load(None, self.base)
        merged: dict[str, dict[str, Any]] = {}
        known: dict[str, str] = {}  # every study's members so far: configuration -> key
        short = {"contact.A": "A", "run.theta": "th", "contact.kn": "kn"}
        for study, spec in self.studies.items():
            grid = spec.get("grid", {})
            keys = list(grid)
            ours: dict[str, str] = {}  # this study's members: configuration -> key in merged
            points = [dict(zip(keys, combo, strict=True))
                      for combo in itertools.product(*(grid[k] for k in keys))]  # fmt: skip
            for point in points + list(spec.get("points", [])):
                point = dict(point)
                own = point.pop("from", None)
                over = {**self.common, **spec.get("set", {}), **point}
                cfg = apply_overrides(base, over, where=f"paper {self.scale} {study}:")
                same = json.dumps(cfg.model_dump(), sort_keys=True)
                ident, parent, via = same, None, None
                if own is not None:
                    links_of = [(key, {over.get(key): up}) for key, up in own.items()]
                    pool = {**known, **ours}
                else:
                    links_of = [(key, links) for key, links in spec.get("from", {}).items()
                                if point.get(key) in links]  # fmt: skip
                    pool = ours
                # How long the member runs on once steady is its own: the parent is found
                # without it.
                mine = {k: v for k, v in over.items() if k != "run.steady_windows"}
                for key, links in links_of:
                    up = apply_overrides(base, {**mine, key: links[over.get(key)]})
                    parent = pool.get(json.dumps(up.model_dump(), sort_keys=True))
                    if parent is None:
                        raise ConfigError(f"paper {self.scale} {study}: {key} = "
                                          f"{over.get(key)} continues {links[over.get(key)]}, "
                                          "which must come before it in the plan")
                    ident = f"{same}|from:{parent}"
                    via = f"{short.get(key, key)}{links[over.get(key)]:g}"
                entry = merged.setdefault(ident, {"set": over, "studies": [], "cfg": cfg,
                                                  "parent": parent, "via": via})  # fmt: skip
                entry["studies"].append(study)
                ours[same] = ident
            known.update(ours)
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
    # stops. Members run until their regime is known; A = 0.025 and 0.075 continue the steady
    # states of A = 0 and 0.05 (SPEC §5: the phase diagram is from rest). A flat 50 tau trend
    # left the slow members (A = 0, 26-30 deg, H = 30 d) 1-19 % short of steady
    # (reports/laptop/README.md): they run until the approach fit finds them levelled, at
    # most 700 tau (30 deg at A = 0.1 levelled at 840, H = 30 d at 1 150).
    "laptop": Plan(
        scale="laptop", base="quick",
        common={"geometry.Lx": 10.0, "geometry.Ly": 10.0, "geometry.H": 24.0,
                "run.theta": 25.0, "run.until": "steady", "run.steady_rule": "approach",
                "run.max_time": 700.0, "run.average_time": 50.0, "run.seed": 1,
                "output.dump_every": 0, "output.checkpoint_every": 50_000},
        studies={
            # 30 deg at A = 0.1 still approached at 700 tau, its relaxation time ~330 tau.
            "phase": {"grid": {"run.theta": [20.0, 25.0], "contact.A": [0.0, 0.1]},
                      "points": [{"run.theta": 30.0, "contact.A": 0.0},
                                 {"run.theta": 30.0, "contact.A": 0.1, "run.max_time": 1300.0}]},
            "A": {"grid": {"contact.A": _LAP_A},
                  "points": [{"contact.A": 0.1, "run.seed": 2}],
                  "from": {"contact.A": {0.025: 0.0, 0.075: 0.05}}},
            # At A = 0.1 the modified Bagnold law's kappa is zero within its errors, so Omega
            # is unbounded there (reports/laptop); at A = 0.025 and 0.05 it is determined. The
            # steeper members continue the 25 deg steady flows of the A study. They run on for
            # 3 windows once steady: a continued flow has no earlier windows of its own for the
            # errors' wander between windows, and Omega wanders by more than a window's errors.
            "theta": {"set": {"contact.A": 0.1}, "grid": {"run.theta": [25.0]},
                      "points": [{"run.theta": 26.0, "run.steady_windows": 3},
                                 *({"run.theta": th, "contact.A": a, "run.steady_windows": 3,
                                    "from": {"run.theta": 25.0}}
                                   for a in (0.025, 0.05) for th in (26.0, 27.0))]},
            # H = 30 d relaxes over ~320 tau, still crept at 700 and at 1 000 (reports/laptop).
            "H": {"set": {"contact.A": 0.05}, "grid": {"geometry.H": [18.0, 24.0]},
                  "points": [{"geometry.H": 30.0, "run.max_time": 1600.0}]},
            "kn": {"set": {"contact.A": 0.0}, "grid": {"contact.kn": [5e4, 2e5, 8e5]}},
        },
        ref_theta=25.0, theta_A=0.1,
        note="laptop: 10x10 d footprint, H = 24 d (18-30), theta = 25 (26-27), until levelled (at "
             "most 700 tau; 1 300 at 30 deg, 1 600 at H = 30 d); A scaled by (24/300) "
             "sin25/sin22 to keep eq. 11's w/H (SPEC §8)",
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
