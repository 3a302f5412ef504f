"""Prepared device check for a GPU machine (issue 5): CPU-vs-GPU parity on a small chute, then
grain-steps/s of the paper's H = 100 and H = 300 systems at A = 0 and 0.8. One table.

    bash benchmarks/gpu_check.sh            # on the GPU machine (no network needed)
    NUMBA_ENABLE_CUDASIM=1 python benchmarks/gpu_check.py --tiny   # plumbing, anywhere

The large states are dense jittered lattices on a frozen base (not settled: settling 125 000
grains on the CPU would take longer than the check), tilted to 22 deg; timing covers the steps
after a warm-up, including the neighbour-list rebuilds (on the device). The last column runs the
profile sampler (on the device too) every 100 steps, as ``chuteflow run`` does.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from chuteflow import Simulation


def dense_bed(Lx: float, Ly: float, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    s = 1.01
    nx, ny = int(Lx // s), int(Ly // s)
    layers = -(-n // (nx * ny))
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(layers), indexing="ij"),
                 -1).reshape(-1, 3)[:n]  # fmt: skip
    x = (g + 0.5) * [Lx / nx, Ly / ny, s] + [0, 0, 1.0]
    x[:, :2] += rng.uniform(-0.004, 0.004, (n, 2))
    b = np.stack(np.meshgrid(np.arange(int(Lx)), np.arange(int(Ly)), indexing="ij"), -1)
    xb = np.column_stack([(b.reshape(-1, 2) + 0.5) * [Lx / int(Lx), Ly / int(Ly)],
                          np.zeros(b.size // 2)])  # fmt: skip
    X = np.vstack([xb, x])
    fr = np.arange(len(X)) < len(xb)
    V = np.zeros_like(X)
    V[~fr] = rng.normal(0, 0.05, (n, 3))
    return X, V, fr


def make(n, Lx, Ly, A, device, theta=22.0):
    X, V, fr = dense_bed(Lx, Ly, n)
    th = np.radians(theta)
    return Simulation.from_grains(X, V, frozen=fr, box=(Lx, Ly), device=device,
                                  gravity=(np.sin(th), 0.0, -np.cos(th)), A=A)  # fmt: skip


def parity(n: int, steps: int) -> float:
    a = make(n, 10.0, 10.0, 0.8, "cpu").run(steps)
    b = make(n, 10.0, 10.0, 0.8, "cuda").run(steps)
    return float(np.abs(a.positions - b.positions).max())


def rate(n: int, A: float, steps: int, Lx: float, Ly: float,
         sample_every: int = 0) -> tuple[float, int]:  # fmt: skip
    from chuteflow.measure import ProfileSampler

    sim = make(n, Lx, Ly, A, "cuda")
    sim.run(min(200, steps))  # compile, warm up
    sampler = ProfileSampler(float(sim.s["x"][:, 2].max()) + 10.0, 1.0, 10**9)
    if sample_every:
        sampler.sample(sim)
    r0 = sim.n_rebuilds
    t0 = time.perf_counter()
    if sample_every:
        for _ in range(steps // sample_every):
            sim.run(sample_every)
            sampler.sample(sim)
        sampler._flush()
    else:
        sim.run(steps)
    return n * steps / (time.perf_counter() - t0), sim.n_rebuilds - r0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--tiny", action="store_true", help="small sizes (simulator plumbing)")
    ap.add_argument("--steps", type=int, default=2000)
    a = ap.parse_args()
    sizes = {"H100": 42_000, "H300": 125_000} if not a.tiny else {"tiny": 60}
    steps = a.steps if not a.tiny else 20
    dev = parity(300 if not a.tiny else 40, 500 if not a.tiny else 20)
    print(f"parity, small cohesive bed, CPU vs GPU: max |dx| = {dev:.3e} d")
    print(f"{'system':>7} {'A':>4} {'steps':>6} {'rebuilds':>8} {'grain-steps/s':>14} "
          f"{'+ profiles/100':>15}")
    L = (40.0, 10.0) if not a.tiny else (5.0, 5.0)
    for name, n in sizes.items():
        for A in (0.0, 0.8):
            r, reb = rate(n, A, steps, *L)
            rs = rate(n, A, steps, *L, sample_every=100 if not a.tiny else 10)[0]
            print(f"{name:>7} {A:4.1f} {steps:6d} {reb:8d} {r:14.3e} {rs:15.3e}", flush=True)


if __name__ == "__main__":
    main()
