"""Set-up of a chute (SPEC §5): rough base from a slice of a random packing, filling, settling,
tilting. Every step uses the same engine as the run.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .config import Config, ContactConfig, EngineConfig
from .engine import Simulation

# The packing that the base is cut from: poured frictionless grains, which pack densely and
# randomly a few layers above the ordered floor they are poured on.
_PACK_LAYERS = 12
_PACK_SLICE_Z = 4.0  # bottom of the slice above the floor [d]; well clear of its order


def lattice_sites(Lx: float, Ly: float, z0: float, n_layers: int, spacing: float) -> np.ndarray:
    """Sites of a simple-square-stacked lattice filling Lx x Ly from z0 upward [d]."""
    nx = max(int(Lx // spacing), 1)
    ny = max(int(Ly // spacing), 1)
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(n_layers), indexing="ij")
    sites = np.stack(
        [(ix + 0.5) * (Lx / nx), (iy + 0.5) * (Ly / ny), z0 + iz * spacing], axis=-1
    ).reshape(-1, 3)
    return sites[np.lexsort((sites[:, 0], sites[:, 1], sites[:, 2]))]


def settle(
    sim: Simulation,
    max_time: float,
    ke_per_grain: float,
    check_every: int = 1000,
    progress: Callable[[Simulation, float], None] | None = None,
) -> float:
    """Run until the kinetic energy per flowing grain is below ``ke_per_grain`` [m g d] (after
    at least ``check_every`` steps) or ``max_time`` [tau] has passed. Returns the final KE/grain.
    """
    n_mob = max(int(np.count_nonzero(~sim.grains.frozen)), 1)
    t_end = sim.time + max_time
    ke = math.inf
    while sim.time < t_end - 0.5 * sim.dt:
        sim.run(min(check_every, int(round((t_end - sim.time) / sim.dt))))
        sim.check()
        ke = sum(sim.kinetic_energy()) / n_mob
        if progress is not None:
            progress(sim, ke)
        if ke < ke_per_grain:
            break
    return ke


def make_base(
    Lx: float, Ly: float, thickness: float, rng: np.random.Generator, engine: EngineConfig,
    dt: float = 1e-4,
) -> np.ndarray:  # fmt: skip
    """Frozen base grains (M, 3) [d]: a slice of a random packing, z from 0 to ``thickness``.

    The packing: frictionless, strongly damped grains poured on a square floor in the periodic
    Lx x Ly box and settled (volume fraction about 0.63); the slice is taken from its bulk, above
    the floor's ordering (SPEC §2). Its areal density is about 1.15 grains per d^2 per d of
    thickness, which leaves no hole a grain can fall through.
    """
    floor = lattice_sites(Lx, Ly, 0.0, 1, 1.0)
    sites = lattice_sites(Lx, Ly, 1.1, _PACK_LAYERS, 1.05)
    sites[:, :2] += rng.uniform(-0.05, 0.05, size=(sites.shape[0], 2))
    x = np.vstack([floor, sites])
    v = np.zeros_like(x)
    v[floor.shape[0] :] = rng.normal(0.0, 0.3, size=(sites.shape[0], 3))
    frozen = np.zeros(x.shape[0], bool)
    frozen[: floor.shape[0]] = True
    sim = Simulation(
        x, v, np.zeros_like(x), frozen, (Lx, Ly), (True, True), (0.0, 0.0, -1.0),
        ContactConfig(mu=0.0, gamma_n=200.0), dt, engine,
    )  # fmt: skip
    settle(sim, max_time=5.0, ke_per_grain=1e-3)
    pos = sim.positions[~sim.frozen]
    sel = (pos[:, 2] >= _PACK_SLICE_Z) & (pos[:, 2] < _PACK_SLICE_Z + thickness)
    base = pos[sel]
    base[:, 2] -= _PACK_SLICE_Z
    return base


def fill(
    base: np.ndarray, Lx: float, Ly: float, n: int, rng: np.random.Generator,
    spacing: float = 1.1,
) -> np.ndarray:  # fmt: skip
    """Positions of ``n`` flowing grains on a jittered lattice above the base, no overlaps."""
    nx = max(int(Lx // spacing), 1)
    ny = max(int(Ly // spacing), 1)
    per_layer = nx * ny
    n_layers = -(-n // per_layer)
    z0 = float(base[:, 2].max()) + 1.0 + 0.05 if base.size else 0.5
    sites = lattice_sites(Lx, Ly, z0, n_layers, spacing)
    # Fill whole layers; the top one partly, at random sites.
    full = (n_layers - 1) * per_layer
    top = rng.choice(per_layer, size=n - full, replace=False)
    pos = np.vstack([sites[:full], sites[full:][np.sort(top)]])
    jitter = 0.5 * (spacing - 1.0) * 0.9
    pos += rng.uniform(-jitter, jitter, size=pos.shape) * np.array([1.0, 1.0, 0.0])
    return pos


def build_chute(
    cfg: Config, progress: Callable[[Simulation, float], None] | None = None
) -> tuple[Simulation, dict[str, float]]:
    """Base, filling and settling under gravity normal to the base (SPEC §5.1-2).

    Returns the settled simulation (gravity still normal) and facts about the set-up. Call
    :func:`tilt` to start the flow.
    """
    g = cfg.geometry
    rng = np.random.default_rng(cfg.run.seed)
    base = make_base(g.Lx, g.Ly, g.base_thickness, rng, cfg.engine, cfg.run.dt)
    n = g.n_flowing()
    grains = fill(base, g.Lx, g.Ly, n, rng)
    x = np.vstack([base, grains])
    v = np.zeros_like(x)
    v[base.shape[0] :] = rng.normal(0.0, 0.1, size=(n, 3))
    frozen = np.zeros(x.shape[0], bool)
    frozen[: base.shape[0]] = True
    sim = Simulation(
        x, v, np.zeros_like(x), frozen, (g.Lx, g.Ly), (True, True), (0.0, 0.0, -1.0),
        cfg.contact, cfg.run.dt, cfg.engine,
    )  # fmt: skip
    ke = settle(sim, cfg.run.settle_max_time, cfg.run.settle_ke, progress=progress)
    info = {
        "n_base": float(base.shape[0]),
        "n_flowing": float(n),
        "base_top": float(base[:, 2].max()) + 0.5,
        "settle_time": sim.time,
        "settle_ke_per_grain": ke,
    }
    return sim, info


def tilt(sim: Simulation, theta_deg: float) -> None:
    """Gravity g = (sin theta, 0, -cos theta) (SPEC §2)."""
    th = math.radians(theta_deg)
    sim.set_gravity((math.sin(th), 0.0, -math.cos(th)))
