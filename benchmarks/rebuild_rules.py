"""How often each skin rule would rebuild the list on one recorded trajectory.

    python benchmarks/rebuild_rules.py STATE.npz [STEPS] [--dz 1.0]

Runs a saved state (a run's ``final.npz``, ``benchmarks/.cache/flowing_N.npz``) STEPS steps,
recording every grain's unwrapped position and velocity, then replays the trajectory under
SPEC §4's rule (a rebuild once a grain moved half the skin), under the engine's shear frame
("shear": ``engine/skin.py``, the frame made by ``skin.shear_frame`` from the cell grid's
layers, as ``neighbor.rebuild`` makes it), and under two variants with the profile made here
in NumPy from layers ``--dz`` thick: a global ("layers") and a per-grain ("local") steepest
slope. A list is a superset of the pairs in reach under any of them, so one trajectory serves
all: the rebuilds per 1 000 steps are the rules' own, not a run's round-off. The run recorded
itself rebuilt by the engine's rule; its count is printed beside, and "shear" should match it
(the replay takes the velocities after a step's last kick, the engine those at its rebuild,
half a kick before).
"""

from __future__ import annotations

import argparse

import numpy as np

from chuteflow import Simulation
from chuteflow.engine.neighbor import cell_grid, cell_sort
from chuteflow.engine.skin import shear_frame


def engine_frame(x: np.ndarray, v: np.ndarray, frozen: np.ndarray, sim: Simulation):
    """The engine's frame at a rebuild (``neighbor.rebuild``): u_ref (N,) in the grains' order,
    the shear [1/tau] and the frozen grains' largest |U| [sqrt(g d)]."""
    xw = x.copy()
    for a in range(2):
        if sim.periodic[a]:
            xw[:, a] = np.mod(xw[:, a], sim.box[a])
    lo, inv_cs, ncell = cell_grid(sim.box, sim.periodic, sim.list_range, xw)
    order, cell_start, _ = cell_sort(xw, lo, inv_cs, ncell)
    nxy = int(ncell[0] * ncell[1])
    u_sorted, (shear, base) = shear_frame(xw[order], v[order], frozen[order],
                                          cell_start[::nxy], lo[2], inv_cs[2])  # fmt: skip
    u = np.empty_like(u_sorted)
    u[order] = u_sorted
    return u, float(shear), float(base)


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


def replay(X: np.ndarray, V: np.ndarray, sim: Simulation, dz: float, rule: str) -> list[int]:
    """The steps between rebuilds under ``rule`` (plain, shear, layers, local)."""
    dt, moving, skin, reach = sim.dt, ~sim.frozen, sim.engine.skin, sim.reach
    steps, i0, out = X.shape[0] - 1, 0, []
    while True:
        x0 = X[i0]
        if rule == "shear":
            u, shear, base = engine_frame(x0, V[i0], ~moving, sim)
        else:
            u, shear, local, base = frame(x0, V[i0], moving, dz, reach)
        for j in range(i0 + 1, steps + 1):
            s = (j - i0) * dt
            e = X[j] - x0
            if rule == "plain":
                due = 2 * np.sqrt((e**2).sum(1).max()) >= skin
            else:
                e[:, 0] -= s * u
                size = np.sqrt((e[moving] ** 2).sum(1))
                E = max(size.max(), s * base)
                if rule in ("shear", "layers"):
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
    V = np.empty_like(X)
    sim.backend.rebuild()  # every rule starts from a list built at the first recorded step
    X[0], V[0] = sim.positions + sim.image_flags * L, sim.velocities
    n0 = sim.n_rebuilds
    for k in range(a.steps):
        sim.run(1)
        X[k + 1], V[k + 1] = sim.positions + sim.image_flags * L, sim.velocities
    ran = 1000 * (sim.n_rebuilds - n0) / a.steps
    print(f"{a.state}: {sim.n} grains ({moving.sum()} moving), skin {sim.engine.skin} d, "
          f"reach {sim.reach} d, {a.steps} steps, layers {a.dz} d; the run itself "
          f"({sim.engine.skin_frame} frame): {ran:.2f} rebuilds per 1 000 steps")  # fmt: skip
    for rule in ("plain", "shear", "layers", "local"):
        gaps = replay(X, V, sim, a.dz, rule)
        rate = 1000 * len(gaps) / a.steps
        spread = f"{min(gaps)}-{max(gaps)}" if gaps else "none"
        print(f"  {rule:>6}: {rate:5.2f} rebuilds per 1 000 steps (steps between: {spread})")


if __name__ == "__main__":
    main()
