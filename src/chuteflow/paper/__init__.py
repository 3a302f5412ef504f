"""``chuteflow paper``: the sweeps behind the paper's Figs. 2-8, the figures, and a report that
puts our numbers beside the paper's six claims (SPEC §8).

A *plan* per scale lists *studies* (phase, A, theta, H, kn), each a grid of overrides on a common
base. Members shared by studies run once. ``--scale`` chooses:

- ``smoke``: plumbing only (tiny beds, a few hundred steps of flow); minutes, in CI.
- ``laptop``: a 10 x 10 footprint, beds of 18-30 d, each member run until its regime is known
  (a steady one until the approach fit finds it levelled; at most 700 tau, the two slowest
  1 300 and 1 600), A scaled so that eq. 11's w/H is that of the paper's H = 300 runs
  (SPEC §8); about 4 h on 2 cores, resumable.
- ``full``: the paper's sizes (42 000-125 000 grains, 10^7 steps) on a GPU.

Output: DIR/sweep.toml, DIR/sweep.csv, DIR/members/*, DIR/figures/figN_*.png + .csv, DIR/report.md.

The package: ``plans`` (the studies per scale), ``members`` (a member's results as the claims
read them), ``figures`` (Figs. 2-8), ``claims`` (one function per claim), ``report``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..files import atomic_write_text
from ..sweep import run_sweep
from .claims import CLAIMS, Claim, claims
from .members import Result, collect
from .plans import PLANS, Plan, plan
from .report import make_report

__all__ = ["CLAIMS", "PLANS", "Claim", "Plan", "Result", "claims", "collect", "make_report",
           "plan", "run_paper"]


def run_paper(scale: str, outdir: str | Path, plan_only: bool = False,
              **sweep_kw: Any) -> Path:  # fmt: skip
    """Run (or continue) the paper's sweeps at ``scale`` into ``outdir``, then the report."""
    out = Path(outdir)
    sw = plan(scale).sweep()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "sweep.toml", sw.to_toml())
    atomic_write_text(out / "paper_scale.txt", scale + "\n")
    if plan_only:
        return out / "sweep.toml"
    run_sweep(sw, out, **sweep_kw)
    return make_report(out, scale)
