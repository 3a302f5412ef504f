"""The contact trackers' cost of two versions, interleaved: the backend's scan for a sample's
contacts (``cpu.slab_contacts``) and the tracker's update (``ContactLifetimes.add``).

    python benchmarks/bench_trackers.py [REV] [--n 6000] [--samples 40] [--every 100]
                                        [--rounds 5] [--slab 3 8]

A run's lifetime sampling and probes follow the slab's contacts every 20 steps and the whole
bed's every 100 (``bench_samplers.py``). Here the list state of bench_engine.py's flowing
chute is recorded every ``--every`` steps, then replayed through the working tree's and git
revision ``REV``'s scan and a fresh tracker (default HEAD~1, as ab_versions.py exports it),
round after round, so that this noisy machine's slow spells hit both: once for the whole bed,
once for the slab ``--slab`` (d from the bottom of the base). The table gives each one's best
and median round in ms per sample, the scan and the update apart; the two versions must find
and close the same contacts (checked).
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from ab_versions import export  # noqa: E402
from bench_engine import flowing_state  # noqa: E402


def record(n: int, cache: Path, samples: int, every: int) -> tuple[list, tuple, float]:
    """The list state (positions, tags, list) every ``every`` steps, the box's minimum-image
    arrays and that interval [tau]."""
    sim = flowing_state(n, cache)
    out = []
    for _ in range(samples):
        sim.run(every)
        g, p = sim.grains, sim.pairs
        out.append((g.x.copy(), g.tag.copy(), p.row_start.copy(), p.nbr.copy()))
    return out, (sim.space.Lbox, sim.space.inv_L), sim.dt * every


def replay(version, states: list, box: tuple, interval: float, zlo: float,
           zhi: float) -> tuple[float, float, int, int]:  # fmt: skip
    """Seconds per sample of one version's scan and of its tracker's update (at the trackers'
    default range, a run's), fed every state, and the contacts it found and closed."""
    cpu, cls = version
    lt = cls(zlo, zhi, interval)
    scan = add = 0.0
    found = 0
    for k, (x, tag, row_start, nbr) in enumerate(states):
        t0 = time.perf_counter()
        keys, z, rij = cpu.slab_contacts(x, tag, row_start, nbr, *box, zlo, zhi, lt.r2)
        t1 = time.perf_counter()
        lt.add(k * interval, keys, z, rij)
        t2 = time.perf_counter()
        scan, add, found = scan + t1 - t0, add + t2 - t1, found + keys.size
    return scan / len(states), add / len(states), found, int(lt.closed_durations.size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("rev", nargs="?", default="HEAD~1")
    ap.add_argument("--n", type=int, default=6000)
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--every", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--slab", type=float, nargs=2, default=(3.0, 8.0))
    ap.add_argument("--cache", default="benchmarks/.cache")
    a = ap.parse_args()
    states, box, interval = record(a.n, Path(a.cache) / f"flowing_{a.n}.npz", a.samples, a.every)
    with tempfile.TemporaryDirectory() as tmp:
        sys.path.insert(0, tmp)
        versions = {}
        for rev in (a.rev, "work"):
            pkg = export(rev, Path(tmp))
            versions[rev] = (importlib.import_module(f"{pkg}.engine.cpu"),
                             importlib.import_module(f"{pkg}.measure.contacts").ContactLifetimes)
        slabs = {"bed": (-math.inf, math.inf), "slab": tuple(a.slab)}
        for v in versions.values():  # compile
            replay(v, states[:2], box, interval, *slabs["slab"])
        times = {(rev, s): [] for s in slabs for rev in versions}
        counts = {}
        for _ in range(a.rounds):
            for s, (zlo, zhi) in slabs.items():
                for rev, v in versions.items():
                    scan, add, *counts[rev, s] = replay(v, states, box, interval, zlo, zhi)
                    times[rev, s].append((scan, add))
    for s in slabs:
        if counts[a.rev, s] != counts["work", s]:
            raise SystemExit(f"{s}: the versions found or closed different contacts: {counts}")
    print(f"{a.samples} samples every {a.every} steps of the {a.n}-grain chute; the slab "
          f"{a.slab[0]:g}-{a.slab[1]:g} d; ms per sample, best round (median)")
    print(f"{'':5} {'version':>10} {'contacts':>9} {'scan':>14} {'update':>14} {'both':>14}")
    for (rev, s), t in times.items():
        t = 1e3 * np.array(t)
        both = t.sum(axis=1)
        cols = [f"{c.min():6.3f} ({np.median(c):5.3f})" for c in (t[:, 0], t[:, 1], both)]
        print(f"{s:5} {rev:>10} {counts[rev, s][0] / a.samples:9.0f} " + " ".join(cols))
    for s in slabs:
        best = {rev: min(sum(x) for x in times[rev, s]) for rev in versions}
        print(f"{s}: work is {best[a.rev] / best['work']:.2f} x as fast as {a.rev} "
              f"(scan and update, best rounds); {counts['work', s][1]} contacts closed by each")


if __name__ == "__main__":
    main()
