"""Cost of the samplers: the same run with and without them, alternating, best of several.

    python benchmarks/bench_samplers.py [--n 6000] [--steps 4000] [--rounds 4]

Profiles and stress (eq. 8) every 100 steps; contact lifetimes every 10 steps; and as the run
job samples them over the window's last output.lifetime_time and in each lifetime probe
(output.lifetime_probe_every): the slab's every 20 steps and the whole bed's every 100 (one
scan of the list shared by both). A probe costs the run the last case's overhead times
lifetime_time / lifetime_probe_every. The state is bench_engine.py's flowing chute.
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from bench_engine import flowing_state  # noqa: E402

from chuteflow.measure import ContactLifetimes, ProfileSampler  # noqa: E402


def timed(base, steps, profile_every, lifetime_every, threads, bed_every=0):
    sim = copy.deepcopy(base)
    sp = ProfileSampler(float(sim.positions[:, 2].max()) + 10.0, 1.0, 100)
    lt = ContactLifetimes(3.0, 8.0, lifetime_every * sim.dt if lifetime_every else 1.0)
    bed = ContactLifetimes(-math.inf, math.inf, bed_every * sim.dt if bed_every else 1.0)
    every = min(e for e in (profile_every, lifetime_every, bed_every, steps) if e)
    sim.run(100, threads=threads)
    sp.sample(sim)
    lt.sample(sim)  # compile
    t0 = time.perf_counter()
    done = 0
    while done < steps:
        sim.run(every, threads=threads)
        done += every
        if profile_every and done % profile_every == 0:
            sp.sample(sim)
        scan = None
        if bed_every and done % bed_every == 0:  # one scan for both, as LifetimeSampling
            scan = sim.backend.slab_contacts(-math.inf, math.inf, bed.r2)
            bed.sample(sim, scan)
        if lifetime_every and done % lifetime_every == 0:
            lt.sample(sim, scan)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=6000)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--cache", default="benchmarks/.cache")
    a = ap.parse_args()
    base = flowing_state(a.n, Path(a.cache) / f"flowing_{a.n}.npz")
    cases = {"no samplers": (0, 0, 0), "profiles every 100": (100, 0, 0),
             "profiles 100 + lifetimes 10": (100, 10, 0),
             "profiles 100 + slab 20 + bed 100": (100, 20, 100)}  # fmt: skip
    best = {k: float("inf") for k in cases}
    for _ in range(a.rounds):
        for k, (pe, le, be) in cases.items():
            best[k] = min(best[k], timed(base, a.steps, pe, le, a.threads, be))
    ref = best["no samplers"]
    print(f"{a.steps} steps, {base.n} grains, {a.threads} threads, best of {a.rounds}")
    for k, t in best.items():
        print(f"  {k:30s} {t:7.3f} s   overhead {100 * (t / ref - 1):6.1f} %")


if __name__ == "__main__":
    main()
