"""How often each skin rule would rebuild the list on one recorded trajectory.

    python benchmarks/rebuild_rules.py STATE.npz [STEPS] [--dz 1.0]

Runs a saved state (a run's ``final.npz``, ``benchmarks/.cache/flowing_N.npz``) STEPS steps,
recording every grain's unwrapped position, then replays the trajectory under SPEC §4's rule
(a rebuild once a grain moved half the skin) and under the shear frame's (``engine/skin.py``),
the frame's profile made here in NumPy from layers ``--dz`` thick and the velocities of each
rebuild's step, with a global ("shear") and a per-grain ("local") steepest slope. A list is a
superset of the pairs in reach under either rule, so one trajectory serves all three: the
rebuilds per 1 000 steps are the rules' own, not a run's round-off. (The engine's frame takes
its layers from the cell grid; `ab_versions.py --mode step` prints what it did.)
"""

from __future__ import annotations

import argparse

import numpy as np

from chuteflow import Simulation


def frame(x: np.ndarray, v: np.ndarray, moving: np.ndarray, dz: float, reach: float):
    """Reference velocities (N,), the global and per-grain steepest slopes of U(z)."""
    z = x[:, 2]
    z0 = z.min()
    nb = int(np.ceil((z.max() - z0) / dz)) + 1
    b = np.minimum(((z - z0) / dz).astype(int), nb - 1)
    cnt = np.bincount(b, minlength=nb)
    s = np.bincount(b, weights=np.where(moving, v[:, 0], 0.0), minlength=nb)
    full = cnt >= max(4, cnt.max() // 4)
    cz = z0 + (np.arange(nb)[full] + 0.5) * dz
    mean = s[full] / cnt[full]
    slopes = np.abs(np.diff(mean) / np.diff(cz)) if cz.size > 1 else np.zeros(0)
    u = np.interp(z, cz, mean)
    local = np.zeros(z.size)
    for k, slope in enumerate(slopes):  # the segments within reach of each grain's height
        near = (cz[k + 1] > z - reach) & (cz[k] < z + reach)
        local = np.where(near, np.maximum(local, slope), local)
    return np.where(moving, u, 0.0), slopes.max(initial=0.0), local, np.abs(u[~moving]).max(
        initial=0.0)  # fmt: skip


def replay(X: np.ndarray, dt: float, moving: np.ndarray, skin: float, reach: float, dz: float,
           rule: str) -> list[int]:  # fmt: skip
    """The steps between rebuilds under ``rule`` (plain, shear, local)."""
    steps, i0, out = X.shape[0] - 1, 0, []
    while True:
        x0 = X[i0]
        v = (X[min(i0 + 1, steps)] - x0) / dt
        u, shear, local, base = frame(x0, v, moving, dz, reach)
        for j in range(i0 + 1, steps + 1):
            s = (j - i0) * dt
            e = X[j] - x0
            if rule == "plain":
                due = 2 * np.sqrt((e**2).sum(1).max()) >= skin
            else:
                e[:, 0] -= s * u
                size = np.sqrt((e[moving] ** 2).sum(1))
                E = max(size.max(), s * base)
                if rule == "shear":
                    due = 2 * E + s * shear * (reach + 2 * E) >= skin
                else:  # each grain's own slope, the reach widened by the skin (skin.py)
                    due = 2 * max((size + s * local[moving] * (reach + skin) / 2).max(),
                                  s * base) >= skin  # fmt: skip
            if due:
                out.append(j - i0)
                i0 = j
                break
        else:
            return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("state")
    ap.add_argument("steps", type=int, nargs="?", default=3000)
    ap.add_argument("--dz", type=float, default=1.0, help="layer thickness of the profile [d]")
    a = ap.parse_args()
    sim, _ = Simulation.load(a.state)
    moving = ~sim.frozen
    L = np.array([sim.box[0], sim.box[1], 0.0])
    X = np.empty((a.steps + 1, sim.n, 3))
    X[0] = sim.positions + sim.image_flags * L
    for k in range(a.steps):
        sim.run(1)
        X[k + 1] = sim.positions + sim.image_flags * L
    print(f"{a.state}: {sim.n} grains ({moving.sum()} moving), skin {sim.engine.skin} d, "
          f"reach {sim.reach} d, {a.steps} steps, layers {a.dz} d")  # fmt: skip
    for rule in ("plain", "shear", "local"):
        gaps = replay(X, sim.dt, moving, sim.engine.skin, sim.reach, a.dz, rule)
        rate = 1000 * len(gaps) / a.steps
        spread = f"{min(gaps)}-{max(gaps)}" if gaps else "none"
        print(f"  {rule:>5}: {rate:5.2f} rebuilds per 1 000 steps (steps between: {spread})")


if __name__ == "__main__":
    main()
