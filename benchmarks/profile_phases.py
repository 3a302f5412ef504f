"""Where a grain-step's time goes on the CPU: the pair pass (forces and their gather), the kick +
drift done in the same pass, the neighbour-list rebuild (per rebuild and per step at the rate a
run rebuilds), the rest.

    python benchmarks/profile_phases.py [--n 6000] [--threads 1] [--steps 2000]

The state is bench_engine's flowing chute (made once and cached). Each phase is timed alone on
that state, best of ``--repeats``, and given in ns per grain-step (all grains: the base's rows
are in the pass too); the pair counts say how many pairs of each kind a grain has: listed,
touching, and in the cohesive gap (1 <= r < 1 + rc, the pairs that take eq. 6 alone).
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import numba
import numpy as np
from numba import njit, prange

from chuteflow.engine import cpu
from chuteflow.engine.integrator import GATHER_KICK_DRIFT, GATHER_ONLY
from chuteflow.engine.space import min_image
from chuteflow.model import P_DT

try:
    from bench_engine import flowing_state
except ImportError:  # run from the repository root
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from bench_engine import flowing_state


@njit(parallel=True, cache=True)
def pair_kinds(x, row_start, nbr, Lbox, inv_L, rcut2):
    """(touching, in the gap, out of range) listed pairs."""
    n = x.shape[0]
    out = np.zeros((n, 3), np.int64)
    for i in prange(n):
        for k in range(row_start[i], row_start[i + 1]):
            dx, dy, dz = min_image(x, i, nbr[k], Lbox, inv_L)
            r2 = dx * dx + dy * dy + dz * dz
            out[i, 0 if r2 < 1.0 else (1 if r2 < rcut2 else 2)] += 1
    return out.sum(axis=0)


def best(fn, repeats: int) -> float:
    fn()  # compile, warm the caches
    t = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t = min(t, time.perf_counter() - t0)
    return t


def profile(sim, steps: int, repeats: int) -> dict[str, float]:
    g, p, sp, n = sim.grains, sim.pairs, sim.space, sim.n
    nt = numba.get_num_threads()
    owner = cpu.chunk_owners(p.row_start, p.chunk_start, p.touch, nt)
    scratch = cpu.pass_scratch(p.row_start, p.chunk_start, nt)

    held = sim.params.copy()
    held[P_DT] = 0.0  # the state does not move between repeats

    def pairs(mode):
        cpu.pair_pass(g.x, g.v, g.w, g.f, g.t, g.frozen, p.row_start, p.nbr, p.hist, p.touch,
                      p.wrap, p.chunk_start, owner, sim.backend.acc, sp.Lbox, sp.inv_L, held,
                      sim.gravity, mode, g.x_ref, g.u_ref, 0.0, 0.0025, nt,
                      scratch)  # fmt: skip

    t_pair = best(lambda: pairs(GATHER_ONLY), repeats) / n
    t_gather = best(lambda: pairs(GATHER_KICK_DRIFT), repeats) / n - t_pair
    t_rebuild = best(sim.backend.rebuild, max(repeats // 2, 1)) / n
    run = copy.deepcopy(sim)
    run.run(100)
    r0, s0, t_step = run.n_rebuilds, run.step, np.inf
    for _ in range(5):  # best of five runs of steps / 5: the machine is noisy
        t0 = time.perf_counter()
        run.run(max(steps // 5, 1))
        t_step = min(t_step, (time.perf_counter() - t0) / (n * max(steps // 5, 1)))
    per_step = (run.n_rebuilds - r0) / (run.step - s0)
    g, p = sim.grains, sim.pairs  # renumbered by the rebuilds
    kinds = pair_kinds(g.x, p.row_start, p.nbr, sp.Lbox, sp.inv_L,
                       (1.0 + sim.contact.rc_value) ** 2 if sim.contact.A > 0 else 1.0)
    return {"pair pass": t_pair * 1e9, "kick+drift": t_gather * 1e9,
            "rebuild (each)": t_rebuild * 1e9, "rebuilds/1000 steps": 1000 * per_step,
            "rebuild (per step)": t_rebuild * per_step * 1e9, "step (run)": t_step * 1e9,
            "rest": (t_step - t_pair - t_gather - t_rebuild * per_step) * 1e9,
            "listed/grain": p.npair / n, "touching/grain": kinds[0] / n,
            "gap/grain": kinds[1] / n}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=6000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--cache", default="benchmarks/.cache")
    a = ap.parse_args()
    numba.set_num_threads(a.threads)
    base = flowing_state(a.n, Path(a.cache) / f"flowing_{a.n}.npz")
    rows = {}
    for A in (0.0, 0.8):
        sim = copy.deepcopy(base)
        sim.set_contact(sim.contact.model_copy(update={"A": A}))
        rows[A] = profile(sim, a.steps, a.repeats)
    print(f"{base.n} grains, {a.threads} thread(s), numba {numba.__version__}; ns per grain-step")
    print(f"{'':22} {'A = 0':>9} {'A = 0.8':>9}")
    for k in rows[0.0]:
        print(f"{k:22} {rows[0.0][k]:9.2f} {rows[0.8][k]:9.2f}")


if __name__ == "__main__":
    main()
