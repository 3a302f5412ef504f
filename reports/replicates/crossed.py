"""Does a realisation's level follow its base or its pour? Runs of one state point from rest,
some on their own seed's base and some with ``run.base_seed`` set: one seed's pour (its
filling, velocities and so its packing's history) on another seed's base.

Per crossed run (seed S's pour on seed B's base) its numbers are set against those of the run
of seed S on its own base (the same pour) and of seed B (the same base): the differences, each
in units of their errors. The KE's error is the larger of the window's quoted one and, with
``--persistence`` (the ``persistence.csv`` of ``persistence.py``), that of a window-length
mean from the measured wander (its rms over the runs there); where a run was continued there,
its continuation's mean (unchosen by the stopping rule) stands for its level. A level that
follows the base lies near seed B's and far from seed S's. Writes ``crossed.csv`` (a row per
crossed run and number).

Usage: python reports/replicates/crossed.py RUN [RUN ...] [--persistence CSV] [-o OUT]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import tomllib

from chuteflow.replicates import ERROR_KEYS
from chuteflow.results import lookup

#: The numbers compared: the level (KE), the plug's place and the slip at the base.
NUMBERS = ("regime_rule.ke_per_grain", "plug_thickness", "modified_bagnold.v_slip")
KE = NUMBERS[0]


def load(run: Path) -> dict:
    """A run's seed, base seed and numbers with their quoted errors."""
    for f in ("config.toml", "analysis/summary.json"):
        if not (run / f).exists():
            raise SystemExit(f"crossed: {run / f} is missing")
    cfg = tomllib.loads((run / "config.toml").read_text())["run"]
    summary = json.loads((run / "analysis/summary.json").read_text())
    if summary.get("regime") != "steady":
        raise SystemExit(f"crossed: {run} is {summary.get('regime')}, not steady")
    if cfg.get("start_from"):
        raise SystemExit(f"crossed: {run} continues another run; runs from rest are compared")
    seed = int(cfg.get("seed", 0))
    base = cfg.get("base_seed")
    out = {"name": run.name, "seed": seed, "base": seed if base is None else int(base)}
    for k in NUMBERS:
        v, e = lookup(summary, k), lookup(summary, ERROR_KEYS[k])
        out[k] = (float(v) if v is not None else math.nan,
                  float(e) if e is not None else math.nan)  # fmt: skip
    return out


def with_persistence(runs: list[dict], path: Path | None) -> None:
    """The KE of each run as the wander allows it to be known (in place): a continued run's
    level is its continuation's mean; every window's error is at least the wander's."""
    if path is None:
        return
    rows = {r["name"]: r for r in csv.DictReader(open(path, newline=""))}
    if not rows:
        raise SystemExit(f"crossed: {path} has no runs")
    # A window's error from the wander, its rms over the continued runs (their pooled sd).
    wander = math.sqrt(sum(float(r["ke_window_err_wander"]) ** 2 for r in rows.values())
                       / len(rows))  # fmt: skip
    for r in runs:
        v, e = r[KE]
        if r["name"] in rows:
            p = rows[r["name"]]
            r[KE] = (float(p["ke_cont"]), float(p["ke_cont_err"]))
            r["ke_from"] = "continuation"
        else:
            r[KE] = (v, max(e, wander))
            r["ke_from"] = "window"


def compare(runs: list[dict]) -> list[dict]:
    """Per crossed run and number: the differences from its pour's run and its base's run."""
    own = {r["seed"]: r for r in runs if r["seed"] == r["base"]}
    out = []
    for r in runs:
        if r["seed"] == r["base"]:
            continue
        if r["seed"] not in own or r["base"] not in own:
            raise SystemExit(f"crossed: {r['name']} (seed {r['seed']} on the base of seed "
                             f"{r['base']}) needs both seeds' runs on their own bases")
        pour, base = own[r["seed"]], own[r["base"]]
        for k in NUMBERS:
            (v, e), (vp, ep), (vb, eb) = r[k], pour[k], base[k]
            dp, db = v - vp, v - vb
            sp, sb = dp / math.hypot(e, ep), db / math.hypot(e, eb)
            out.append({"run": r["name"], "number": k, "value": v, "err": e,
                        "pour_run": pour["name"], "pour_value": vp, "pour_err": ep,
                        "base_run": base["name"], "base_value": vb, "base_err": eb,
                        "minus_pour": dp, "minus_pour_sigma": sp, "minus_base": db,
                        "minus_base_sigma": sb, "follows": follows(sp, sb)})
    return out


def follows(sigma_pour: float, sigma_base: float) -> str:
    """Which parent a number follows: the one it lies within 2 sigma of, the other beyond."""
    near_p, near_b = abs(sigma_pour) < 2, abs(sigma_base) < 2
    if near_b and not near_p:
        return "base"
    if near_p and not near_b:
        return "pour"
    return "both" if near_p else "neither"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--persistence", type=Path, default=None)
    ap.add_argument("-o", "--out", type=Path, default=Path("crossed"))
    a = ap.parse_args(argv)
    runs = [load(r) for r in a.runs]
    with_persistence(runs, a.persistence)
    rows = compare(runs)
    if not rows:
        raise SystemExit("crossed: no run on another seed's base (run.base_seed)")
    a.out.mkdir(parents=True, exist_ok=True)
    with open(a.out / "crossed.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(rows[0]))
        wr.writeheader()
        wr.writerows(rows)
    for r in runs:
        src = f" ({r['ke_from']})" if "ke_from" in r else ""
        print(f"{r['name']}: seed {r['seed']}, base of seed {r['base']}; " + "; ".join(
            f"{k} {r[k][0]:.3f} +- {r[k][1]:.3f}" + (src if k == KE else "") for k in NUMBERS))
    print()
    for x in rows:
        print(f"{x['run']} {x['number']}: {x['value']:.3f} +- {x['err']:.3f}; minus its pour's "
              f"({x['pour_run']}) {x['minus_pour']:+.3f} ({x['minus_pour_sigma']:+.1f} sigma), "
              f"minus its base's ({x['base_run']}) {x['minus_base']:+.3f} "
              f"({x['minus_base_sigma']:+.1f} sigma): follows {x['follows']}")


if __name__ == "__main__":
    main()
