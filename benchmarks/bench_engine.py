"""Engine throughput: grain-steps per second on a dense flowing chute, 1 and 2 threads.

    python benchmarks/bench_engine.py [--n 6000] [--steps 4000] [--threads 1 2] [--skin 0.1 0.2]
    python benchmarks/bench_engine.py --state runs/quick-A0/final.npz --A 0 --skin 0.1 0.2

``--state`` times a saved state instead (a run's ``final.npz``: a fast flow rebuilds its list
far more often than the dense chute, and its best skin is larger).

The state: a 40 x 10 chute with N flowing grains on a rough base (SPEC §5), settled, tilted to
theta = 24 deg and run with A = 0 until it flows; the same state is then timed with A = 0 and
A = 0.8 (cohesion computed in the same pass as the contacts). Grain-steps/s counts flowing grains.
The last column divides by issue 2's anchor (LAMMPS gran/hooke/history on this kind of machine,
40 x 10 chute at 24 deg: about 12 M grain-steps/s on 1 core and 22 M on 2 MPI ranks; about 6 and
12 M with the cohesion as a tabulated overlay): a rough guide only. The comparison that counts is
``bench_vs_lammps.py``: both engines on this same state, the same cores, in one run (there LAMMPS
does ~12.7, ~24, ~6.8 and ~16 M on this 2-core machine).
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import numba
import numpy as np

from chuteflow import Simulation, preset
from chuteflow.setup import build_chute, tilt

LAMMPS_REF = {(0.0, 1): 12e6, (0.0, 2): 22e6, (0.8, 1): 6e6, (0.8, 2): 12e6}


def flowing_state(n: int, cache: Path) -> Simulation:
    if cache.exists():
        return Simulation.load(cache)[0]
    cfg = preset(
        "quick",
        contact={"A": 0.0},
        geometry={"Lx": 40.0, "Ly": 10.0, "N": n},
        run={"theta": 24.0, "settle_max_time": 10.0, "settle_ke": 1e-3, "seed": 1},
    )
    sim, _ = build_chute(cfg)
    tilt(sim, 24.0)
    sim.run(100_000)  # 10 tau of flow: a developed, dense flow
    cache.parent.mkdir(parents=True, exist_ok=True)
    sim.save(cache)
    return sim


def time_run(sim: Simulation, steps: int, threads: int, repeats: int) -> tuple[float, int]:
    """Best wall time of ``repeats`` consecutive runs of ``steps`` (the machine is noisy)."""
    sim.run(200, threads=threads)  # warm-up (compilation, caches)
    best, rebuilds = float("inf"), 0
    for _ in range(repeats):
        r0 = sim.n_rebuilds
        t0 = time.perf_counter()
        sim.run(steps, threads=threads)
        wall = time.perf_counter() - t0
        if wall < best:
            best, rebuilds = wall, sim.n_rebuilds - r0
    return best, rebuilds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=6000, help="flowing grains")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5, help="best of this many runs")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--A", type=float, nargs="+", default=[0.0, 0.8])
    ap.add_argument("--skin", type=float, nargs="+", default=[None], help="skins to try [d]")
    ap.add_argument("--cache", default="benchmarks/.cache")
    ap.add_argument("--state", type=Path, help="a saved state instead of the dense chute")
    args = ap.parse_args()
    if args.state and not args.state.is_file():
        ap.error(f"--state: no such file {args.state}")
    if args.state:
        base = Simulation.load(args.state)[0]
    else:
        base = flowing_state(args.n, Path(args.cache) / f"flowing_{args.n}.npz")
    n_flow = int(np.count_nonzero(~base.grains.frozen))
    vx = float(base.grains.v[~base.grains.frozen, 0].mean())
    where = args.state or "40 x 10, theta = 24 deg"
    print(f"state: {n_flow} flowing + {base.n - n_flow} base grains, {where}, "
          f"mean v_x = {vx:.2f} v0, {base.contact_count() / n_flow:.2f} contacts/grain, "
          f"{base.pairs.npair / n_flow:.2f} list pairs/grain")  # fmt: skip
    print(f"numba {numba.__version__}, {numba.config.NUMBA_NUM_THREADS} threads available")
    print(f"{'A':>5} {'threads':>7} {'skin':>5} {'steps':>6} {'wall s':>7} {'rebuilds':>8} "
          f"{'M grain-steps/s':>16} {'vs anchor':>14}")  # fmt: skip
    for A in args.A:
        for skin in args.skin:
            for th in args.threads:
                sim = copy.deepcopy(base)
                eng = sim.engine if skin is None else sim.engine.model_copy(update={"skin": skin})
                sim.set_contact(sim.contact.model_copy(update={"A": A}), engine=eng)
                wall, reb = time_run(sim, args.steps, th, args.repeats)
                rate = n_flow * args.steps / wall
                ref = LAMMPS_REF.get((A, th))
                ratio = f"{rate / ref:.2f}x" if ref else "-"
                print(f"{A:5.2f} {th:7d} {sim.engine.skin:5.2f} {args.steps:6d} {wall:7.2f} "
                      f"{reb:8d} {rate / 1e6:16.2f} {ratio:>14}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
