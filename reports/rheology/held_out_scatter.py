"""A stored study's held-out test again, with the scatter between realisations of a bed
(``rheology.bed_scatter`` and ``held_out_test``), for a study whose own runs are gone: its
held-out beds as its ``local_rheology.json`` gives them, other realisations of them placed
against its laws (``points_against``, no fit made again; each takes the law's error of the bed
it replicates), and more runs that only add to the scatter (grouped by their state points).
A realisation given with ``--replicate`` should be analysed as the study's runs were (the
same averaging window); the runs of ``--run`` only need to be analysed alike among
themselves.

    python reports/rheology/held_out_scatter.py STUDY_DIR OUTDIR \
        [--replicate RUN_DIR=STUDY_RUN] ... [--run RUN_DIR] ...

writes OUTDIR/held_out_scatter.txt (printed too) and held_out_scatter.json. The offsets of an
added run are those of ``LocalRheology``: I_offset = sum I / sum I_law - 1 and phi_offset =
mean(phi - phi_law) over its points in the laws; its velocity offset is not computed (NaN).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from chuteflow.files import atomic_write_text
from chuteflow.results import clean
from chuteflow.rheology import (
    bed_scatter,
    held_out_test,
    inertial_offset,
    load_run,
    points_against,
)

OFFSETS = (("I_offset", 100, ".1f", " %"), ("velocity_offset", 100, ".1f", " %"),
           ("phi_offset", 1, ".4f", ""))  # fmt: skip


def against_study(run_dir: str, study: dict, twin: dict | None) -> dict:
    """A run's offsets from the study's laws, as a held-out run's dict: steady, state_group
    (the twin's name, or the run's state point), offsets, the twin's law errors."""
    r = load_run(run_dir)
    p = points_against([r], study)
    keep = np.array(p["in_law"], bool)
    i, i_law = np.array(p["I"])[keep], np.array(p["I_law"])[keep]
    dphi = (np.array(p["phi"]) - np.array(p["phi_fit"]))[keep]
    q = {"run": r.name, "steady": r.steady, "steadiness": r.steadiness,
         "state_group": twin["run"] if twin else (r.state or r.name),
         "realisation": r.realisation,
         "I_offset": inertial_offset(i, i_law), "phi_offset": float(dphi.mean()),
         "velocity_offset": math.nan, "velocity_offset_err": math.nan}  # fmt: skip
    for key in ("I_offset", "phi_offset"):
        q[key + "_err"] = twin[key + "_err"] if twin else math.nan
    return q


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study", type=Path, help="a chuteflow rheology output directory")
    ap.add_argument("outdir", type=Path)
    ap.add_argument("--replicate", action="append", default=[], metavar="RUN_DIR=STUDY_RUN",
                    help="another realisation of the study's run STUDY_RUN")
    ap.add_argument("--run", action="append", default=[], metavar="RUN_DIR",
                    help="a run that adds to the scatter only, with its own realisations")
    a = ap.parse_args(argv)
    study = json.loads((a.study / "local_rheology.json").read_text())
    entries = {q["run"]: q for q in study["runs"] + study["held_out"]}
    fitted = [dict(q, state_group=q["run"]) for q in study["runs"]]
    held = [dict(q, state_group=q["run"]) for q in study["held_out"]]
    for q in fitted + held:  # JSON keeps NaN as null
        for k, v in list(q.items()):
            q[k] = math.nan if v is None else v
    lines, added = [], []
    for spec in a.replicate:
        run_dir, _, twin = spec.partition("=")
        if twin not in entries:
            raise SystemExit(f"--replicate {spec}: {twin!r} is not a run of {a.study}")
        q = against_study(run_dir, study, entries[twin])
        added.append(q)
        (held if any(h["run"] == twin for h in held) else fitted).append(q)
        lines.append(f"{q['run']}, a realisation of {twin}: I {100 * q['I_offset']:+.1f} % "
                     f"(the twin's {100 * entries[twin]['I_offset']:+.1f} %), phi "
                     f"{q['phi_offset']:+.4f} (the twin's {entries[twin]['phi_offset']:+.4f}); "
                     f"{q['steadiness']}")  # fmt: skip
    extra = [against_study(d, study, None) for d in a.run]
    names = {}
    for q in extra:
        names.setdefault(q["state_group"], []).append(q["run"])
    for q in extra:
        group = names[q["state_group"]]
        q["state_group"] = f"{group[0]} (added)"  # apart from a stored run of that name
        lines.append(f"{q['run']} (scatter only, with {', '.join(group)}): I "
                     f"{100 * q['I_offset']:+.1f} %, phi {q['phi_offset']:+.4f}; "
                     f"{q['steadiness']}")  # fmt: skip
    scatter = bed_scatter(fitted + held + extra)
    test = held_out_test(fitted, held, scatter)
    for key, k, f, u in OFFSETS:
        sc = scatter.get(key)
        if sc:
            lines.append(f"{key}: the scatter between realisations of a bed {k * sc['sd']:{f}}"
                         f"{u} ({sc['dof']} dof, {sc['groups']} beds)")  # fmt: skip
        t = test.get(key)
        if not t:
            continue
        lines.append(f"held out, {key}: weighted mean {k * t['mean'].value:+{f}} +- "
                     f"{k * t['mean'].err:{f}}{u}, chi2/dof {t['chi2_per_dof']:.2f} about 0 "
                     f"with the law's errors alone ({t['n']} runs)")  # fmt: skip
        b = t.get("with_bed_scatter")
        if b:
            lines.append(f"  with the scatter between realisations: mean "
                         f"{k * b['mean'].value:+{f}} +- {k * b['mean'].err:{f}}{u}, chi2/dof "
                         f"{b['chi2_per_dof']:.2f} over {b['n_state_points']} state points "
                         f"(p = {b['p']:.2g})")  # fmt: skip
    text = "\n".join(lines) + "\n"
    print(text, end="")
    a.outdir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.outdir / "held_out_scatter.txt", text)
    atomic_write_text(a.outdir / "held_out_scatter.json", json.dumps(clean(
        {"bed_scatter": scatter, "held_out_test": test, "added": added + extra}),
        indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
