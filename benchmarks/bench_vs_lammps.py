"""chuteflow against LAMMPS on the same state, the same cores, in one run: a ratio.

    pip install lammps mpich        # optional; LD_LIBRARY_PATH must reach libmpi.so.12
    python benchmarks/bench_vs_lammps.py [--n 6000 12000] [--steps 2000] [--rounds 3]

The states are bench_engine.py's dense flowing 40 x 10 chutes at theta = 24 deg with 6 000 and
12 000 flowing grains (cached; made once, a few minutes each). For each state, each round
times chuteflow (1 and 2 threads) and LAMMPS gran/hooke/history (1 and 2 MPI ranks; for A > 0 with
the Gaussian well as a table overlay) on that state for the same number of steps, alternating, so
that the machine's noise hits both; the table keeps each engine's best round. Grain-steps/s count
flowing grains. LAMMPS's own "Loop time" is used for it (no start-up or file reading); its
timing breakdown of that best round (Pair, Neigh, Comm, Modify) is printed beside each row, in
ns per flowing grain-step.
"""

from __future__ import annotations

import argparse
import copy
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_engine import flowing_state  # noqa: E402

from chuteflow.lammps import input_deck, run_lammps, write_cohesion_table, write_data  # noqa: E402


def time_lammps(workdir: Path, ranks: int) -> tuple[float, dict[str, float]]:
    """LAMMPS's loop time [s] and its timing breakdown (section -> average seconds)."""
    log = run_lammps(workdir, "in.bench", ranks)
    m = re.search(r"Loop time of ([0-9.eE+-]+) on (\d+) procs", log)
    if not m:
        raise RuntimeError(f"no loop time in LAMMPS output:\n{log[-2000:]}")
    sections = dict(re.findall(r"^(Pair|Neigh|Comm|Modify)\s*\|\s*\S+\s*\|\s*(\S+)", log, re.M))
    return float(m.group(1)), {k: float(v) for k, v in sections.items()}


def time_chuteflow(base, A: float, skin: float, steps: int, threads: int) -> float:
    sim = copy.deepcopy(base)
    sim.set_contact(sim.contact.model_copy(update={"A": A}),
                    engine=sim.engine.model_copy(update={"skin": skin}))  # fmt: skip
    sim.run(100, threads=threads)  # warm-up
    t0 = time.perf_counter()
    sim.run(steps, threads=threads)
    return time.perf_counter() - t0


def compare(n: int, args: argparse.Namespace) -> list[tuple[int, float, int, float, float]]:
    """Both engines on the n-grain state: (n flowing, A, cores, ours, LAMMPS's) per row."""
    base = flowing_state(n, Path(args.cache) / f"flowing_{n}.npz")
    skin = base.engine.skin if args.skin is None else args.skin
    n_flow = int(np.count_nonzero(~base.grains.frozen))
    theta = float(np.degrees(np.arctan2(base.gravity[0], -base.gravity[2])))
    print(f"state: {n_flow} flowing + {base.n - n_flow} base grains, 40 x 10, theta = "
          f"{theta:.1f} deg, skin {skin} d (both engines), {args.steps} steps, best of "
          f"{args.rounds} alternating rounds")  # fmt: skip
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        wd = Path(tmp)
        write_data(base, wd / "state.data")
        for A in args.A:
            contact = base.contact.model_copy(update={"A": A})
            table, tn = None, 0
            if A > 0:
                tn, _ = write_cohesion_table(contact, wd / "cohesion.table")
                table = "cohesion.table"
            deck = input_deck(contact, base.dt, theta, "state.data", args.steps, skin=skin,
                              table=table, table_n=tn, thermo_every=args.steps)  # fmt: skip
            (wd / "in.bench").write_text(deck)
            for cores in args.cores:
                best_c = best_l = float("inf")
                parts: dict[str, float] = {}
                for _ in range(args.rounds):
                    best_c = min(best_c, time_chuteflow(base, A, skin, args.steps, cores))
                    t, sections = time_lammps(wd, cores)
                    if t < best_l:
                        best_l, parts = t, sections
                rows.append((n_flow, A, cores, n_flow * args.steps / best_c,
                             n_flow * args.steps / best_l))  # fmt: skip
                r = rows[-1]
                print(f"  A = {A:4.2f}, {cores} core(s): chuteflow {r[3] / 1e6:6.2f} M, "
                      f"LAMMPS {r[4] / 1e6:6.2f} M grain-steps/s, ratio {r[3] / r[4]:.2f}; "
                      "LAMMPS's breakdown [ns per grain-step]: " + ", ".join(
                          f"{k} {1e9 * v / (n_flow * args.steps):.1f}" for k, v in parts.items()),
                      flush=True)  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, nargs="+", default=[6000, 12000], help="flowing grains")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--A", type=float, nargs="+", default=[0.0, 0.8])
    ap.add_argument("--cores", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--skin", type=float, default=None, help="both engines (default: ours)")
    ap.add_argument("--cache", default="benchmarks/.cache")
    args = ap.parse_args()

    rows = []
    for n in args.n:
        rows += compare(n, args)
    print()
    print(f"{'grains':>7} {'A':>5} {'cores':>5} {'chuteflow M/s':>14} {'LAMMPS M/s':>11} "
          f"{'ratio':>6}")
    for n, A, cores, c, lmp in rows:
        print(f"{n:7d} {A:5.2f} {cores:5d} {c / 1e6:14.2f} {lmp / 1e6:11.2f} {c / lmp:6.2f}")


if __name__ == "__main__":
    main()
