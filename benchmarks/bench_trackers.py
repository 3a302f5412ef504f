"""The contact trackers' host cost (``ContactLifetimes.add``) of two versions, interleaved.

    python benchmarks/bench_trackers.py [REV] [--n 6000] [--samples 40] [--every 100] [--rounds 5]

A run's lifetime sampling and probes follow the slab's contacts every 20 steps and the whole
bed's every 100 (``bench_samplers.py``); each sample's keys come from the backend, and the
tracker matches them against the contacts it holds, in Python and NumPy. Here the whole bed's
contacts are recorded every ``--every`` steps of bench_engine.py's flowing chute, then replayed
through a fresh tracker of the working tree and of git revision ``REV`` (default HEAD~1, as
ab_versions.py exports it), round after round, so that this noisy machine's slow spells hit
both. The table gives each one's best and median round in ms per sample; the two must close
the same contacts (checked).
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

from chuteflow.constants import LIFETIME_RANGE  # noqa: E402


def record(n: int, cache: Path, samples: int, every: int) -> tuple[list, float]:
    """The whole bed's contacts (keys, midpoint heights, separations) every ``every`` steps,
    and that interval [tau]."""
    sim = flowing_state(n, cache)
    r2 = LIFETIME_RANGE**2  # as a run's trackers find their contacts
    out = []
    for _ in range(samples):
        sim.run(every)
        out.append(tuple(np.array(a) for a in sim.backend.slab_contacts(-math.inf, math.inf, r2)))
    return out, sim.dt * every


def replay(cls: type, scans: list, interval: float) -> tuple[float, int]:
    """Seconds per sample of one tracker fed every scan, and the contacts it closed."""
    lt = cls(-math.inf, math.inf, interval)
    t0 = time.perf_counter()
    for k, (keys, z, rij) in enumerate(scans):
        lt.add(k * interval, keys, z, rij)
    return (time.perf_counter() - t0) / len(scans), int(lt.closed_durations.size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("rev", nargs="?", default="HEAD~1")
    ap.add_argument("--n", type=int, default=6000)
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--every", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--cache", default="benchmarks/.cache")
    a = ap.parse_args()
    scans, interval = record(a.n, Path(a.cache) / f"flowing_{a.n}.npz", a.samples, a.every)
    sizes = [s[0].size for s in scans]
    print(f"{a.samples} samples of the whole bed's contacts every {a.every} steps: "
          f"{min(sizes)}-{max(sizes)} contacts")
    with tempfile.TemporaryDirectory() as tmp:
        sys.path.insert(0, tmp)
        versions = {}
        for rev in (a.rev, "work"):
            pkg = export(rev, Path(tmp))
            versions[rev] = importlib.import_module(f"{pkg}.measure.contacts").ContactLifetimes
        times = {rev: [] for rev in versions}
        closed = {}
        for _ in range(a.rounds):
            for rev, cls in versions.items():
                dt, closed[rev] = replay(cls, scans, interval)
                times[rev].append(dt)
    if len(set(closed.values())) != 1:
        raise SystemExit(f"the versions closed different contacts: {closed}")
    print(f"{'version':>10} {'best ms':>9} {'median ms':>10}")
    for rev, t in times.items():
        print(f"{rev:>10} {1e3 * min(t):9.2f} {1e3 * float(np.median(t)):10.2f}")
    ratio = min(times[a.rev]) / min(times["work"])
    print(f"work is {ratio:.2f} x as fast as {a.rev} (best rounds); {closed['work']} contacts "
          "closed by each")


if __name__ == "__main__":
    main()
