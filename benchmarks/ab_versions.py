"""Two or more versions of chuteflow timed interleaved in one process: the A/B that this noisy
machine allows (separate runs differ by 15-40 %, more than most changes are worth).

    python benchmarks/ab_versions.py 7f65bcf work [--A 0 0.8] [--threads 1 2] [--mode step]

Each version is a git revision (``work`` is the working tree), exported to a temporary folder
and imported under its own package name (``cf_<rev>``: the package imports itself relatively),
so every version's kernels are compiled there (a minute or two each) and live side by side.
The state is bench_engine.py's cached flowing chute (``--n``), loaded by each version. Blocks of
each version and case are timed in turn, round after round, so that the machine's slow spells
hit all of them; the table gives each one's best, first quartile and median block in ns per
grain-step (``--mode step``: ``Simulation.run``, rebuilds included) or per grain and pass
(``--mode pass``: one pair pass at dt = 0, 1 thread only, as profile_phases.py times it) or
per grain and list rebuild (``--mode rebuild``: steps / 20 rebuilds of the same state a block).
``--state FILE`` times a saved state instead (a run's ``final.npz``), with the A of ``--A``;
``--skin S ...`` times each version at each list skin (the state loaded with it).
"""

from __future__ import annotations

import argparse
import importlib
import itertools
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).parent))
from bench_engine import flowing_state  # noqa: E402


def export(rev: str, into: Path) -> str:
    """Version ``rev``'s package as ``into/cf_<rev>``; returns the package name."""
    name = "cf_" + "".join(c if c.isalnum() else "_" for c in rev)
    dest = into / name
    if rev == "work":  # a copy: numba's cache beside the sources must not be shared
        shutil.copytree(ROOT / "src" / "chuteflow", dest,
                        ignore=shutil.ignore_patterns("__pycache__"))  # fmt: skip
        return name
    archive = into / f"{name}.tar"
    with archive.open("wb") as out:
        subprocess.run(["git", "-C", str(ROOT), "archive", rev, "src/chuteflow"], stdout=out,
                       check=True)  # fmt: skip
    with tarfile.open(archive) as tar:
        tar.extractall(into / f"{name}_tree", filter="data")
    (into / f"{name}_tree" / "src" / "chuteflow").rename(dest)
    return name


def make_block(pkg: str, state: Path, A: float, threads: int, mode: str, steps: int,
               skin: float | None = None):  # fmt: skip
    """A function that runs one timed block and returns the grain-steps it did."""
    sim_mod = importlib.import_module(f"{pkg}.engine.simulation")
    sim = sim_mod.Simulation.load(state, **({} if skin is None else {"skin": skin}))[0]
    sim.set_contact(sim.contact.model_copy(update={"A": A}))
    sim.run(20, threads=threads)
    if mode == "step":
        def block() -> int:
            numba.set_num_threads(threads)
            sim.run(steps, threads=threads)
            return steps * sim.n

        block.sim = sim  # its rebuilds per 1 000 steps go in the table
        block.start = (sim.step, sim.n_rebuilds)
        return block
    if mode == "rebuild":
        rebuilds = max(steps // 20, 1)

        def block() -> int:
            numba.set_num_threads(threads)
            for _ in range(rebuilds):
                sim.backend.rebuild()
            return rebuilds * sim.n

        return block
    cpu = importlib.import_module(f"{pkg}.engine.cpu")
    integ = importlib.import_module(f"{pkg}.engine.integrator")
    model = importlib.import_module(f"{pkg}.model")
    g, p, sp = sim.grains, sim.pairs, sim.space
    owner = cpu.chunk_owners(p.row_start, p.chunk_start, p.touch, 1)
    scratch = cpu.pass_scratch(p.row_start, p.chunk_start, 1)
    held = sim.params.copy()
    held[model.P_DT] = 0.0  # the state does not move between blocks
    passes = max(steps // 10, 1)
    # The skin test's arguments: x_ref and half the skin squared before 2026-12-25's shear
    # frame, x_ref, u_ref, s and r2 since.
    test = ((g.x_ref, sim.half_skin2) if hasattr(sim, "half_skin2")
            else (g.x_ref, g.u_ref, 0.0, 0.25 * sim.engine.skin**2))  # fmt: skip

    def block() -> int:
        numba.set_num_threads(1)
        for _ in range(passes):
            cpu.pair_pass(g.x, g.v, g.w, g.f, g.t, g.frozen, p.row_start, p.nbr, p.hist, p.touch,
                          p.wrap, p.chunk_start, owner, sim.backend.acc, sp.Lbox, sp.inv_L, held,
                          sim.gravity, integ.GATHER_ONLY, *test, 1, scratch)  # fmt: skip
        return passes * sim.n

    return block


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("revs", nargs="+", help="git revisions; 'work' is the working tree")
    ap.add_argument("--A", type=float, nargs="+", default=[0.0, 0.8])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--mode", choices=("step", "pass", "rebuild"), default="step")
    ap.add_argument("--n", type=int, default=6000, help="flowing grains of the state")
    ap.add_argument("--steps", type=int, default=200, help="steps per block")
    ap.add_argument("--rounds", type=int, default=16)
    ap.add_argument("--skin", type=float, nargs="+", default=[None],
                    help="list skins [d] to time each version at (default: the state's)")
    ap.add_argument("--cache", default=str(ROOT / "benchmarks" / ".cache"))
    ap.add_argument("--state", type=Path, help="a saved state instead (a run's final.npz, "
                    "checkpoint.npz): a fast flow rebuilds its list far more often")
    a = ap.parse_args()
    if a.state and not a.state.is_file():
        ap.error(f"--state: no such file {a.state}")
    state = a.state or Path(a.cache) / f"flowing_{a.n}.npz"
    if not state.exists():
        flowing_state(a.n, state)  # made once, with the working tree's chuteflow
    threads = [1] if a.mode == "pass" else a.threads
    with tempfile.TemporaryDirectory() as tmp:
        sys.path.insert(0, tmp)
        cases = []
        for rev in a.revs:
            pkg = export(rev, Path(tmp))
            for A, th, skin in itertools.product(a.A, threads, a.skin):
                print(f"compiling and warming {rev}, A = {A}, {th} thread(s), skin {skin}",
                      flush=True)  # fmt: skip
                block = make_block(pkg, state, A, th, a.mode, a.steps, skin)
                cases.append(((rev, A, th, skin), block, []))
        for r in range(a.rounds):
            for _, block, times in cases:
                t0 = time.perf_counter()
                work = block()
                times.append((time.perf_counter() - t0) / work * 1e9)
            print(f"round {r + 1}/{a.rounds}", end="\r", flush=True)
    print()
    unit = {"step": "ns per grain-step", "pass": "ns per grain and pass",
            "rebuild": "ns per grain and rebuild"}[a.mode]
    name = a.state or f"{a.n}-grain"
    print(f"{name} state, {a.mode} mode, {a.rounds} rounds of {a.steps} steps; {unit}")
    print(f"{'version':>12} {'A':>5} {'threads':>7} {'skin':>5} {'best':>7} {'q25':>7} "
          f"{'median':>7} "
          f"{'best / first':>12} {'rebuilds / 1000 steps':>22}")  # fmt: skip
    first = {}
    for (rev, A, th, skin), block, times in cases:
        t = np.array(times)
        first.setdefault((A, th), t.min())
        reb = ""
        if hasattr(block, "sim"):
            steps = block.sim.step - block.start[0]
            reb = f"{1000 * (block.sim.n_rebuilds - block.start[1]) / max(steps, 1):22.2f}"
        sk = "saved" if skin is None else f"{skin:5.3g}"
        print(f"{rev:>12} {A:5.2f} {th:7d} {sk:>5} {t.min():7.1f} {np.quantile(t, 0.25):7.1f} "
              f"{np.median(t):7.1f} {t.min() / first[(A, th)]:12.3f} {reb}")  # fmt: skip


if __name__ == "__main__":
    main()
