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
) -> tuple[np.ndarray, int]:  # fmt: skip
    """Frozen base grains (M, 3) [d], a slice of a random packing, z from 0 to ``thickness``,
    and ``n_plugged``.

    The packing: frictionless, strongly damped grains poured on a square floor in the periodic
    Lx x Ly box and settled (volume fraction about 0.63); the slice is taken from its bulk, above
    the floor's ordering (SPEC §2). Its areal density is about 1.15 grains per d^2 per d of
    thickness. A slice one diameter thick can still hold a hole that a grain falls through
    (about one per 3 000 d^2 of base; README, "A closed base"): :func:`plug_base` closes each
    with frozen grains at its exit, ``n_plugged`` of them (0 for most bases, whose grains are
    then exactly the slice's).
    """
    floor = lattice_sites(Lx, Ly, 0.0, 1, 1.0)
    sites = _pack_sites(Lx, Ly)
    jitter, v_sites = base_draws(Lx, Ly, rng)
    sites[:, :2] += jitter
    x = np.vstack([floor, sites])
    v = np.zeros_like(x)
    v[floor.shape[0] :] = v_sites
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
    return plug_base(base, Lx, Ly)


def _pack_sites(Lx: float, Ly: float) -> np.ndarray:
    return lattice_sites(Lx, Ly, 1.1, _PACK_LAYERS, 1.05)


def base_draws(Lx: float, Ly: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Every random number :func:`make_base` draws for an Lx x Ly base, in its order: its
    packing's (n, 2) jitter [d] and (n, 3) velocities [sqrt(g d)] (the settling and the plugs
    draw none)."""
    n = _pack_sites(Lx, Ly).shape[0]
    return rng.uniform(-0.05, 0.05, size=(n, 2)), rng.normal(0.0, 0.3, size=(n, 3))


def plug_base(base: np.ndarray, Lx: float, Ly: float, h: float = 0.05,
              max_rounds: int = 20) -> tuple[np.ndarray, int]:  # fmt: skip
    """The base with every passage of :func:`base_exits` closed, and how many grains that
    took. Round by round, one frozen grain more at each exit on the plane z = 0, where it is
    farthest from the base's grains (it overlaps none by more than h d, and sits below the
    grains that the flow meets), the exits' points taken greedily at least 1 d apart. No
    random draws: a base without a hole comes back as it is, and the filling after it draws
    the same numbers.
    """
    box = np.array([Lx, Ly])

    def image(d: np.ndarray) -> np.ndarray:
        d[..., :2] -= box * np.round(d[..., :2] / box)
        return d

    n0 = base.shape[0]
    for _ in range(max_rounds):
        exits = base_exits(base, Lx, Ly, h)
        if exits.size == 0:
            return base, base.shape[0] - n0
        d = image(exits[:, None, :] - base[None, :, :])
        clear = np.sqrt((d**2).sum(axis=2)).min(axis=1)
        plugs: list[np.ndarray] = []
        for k in np.argsort(-clear, kind="stable"):
            p = exits[k]
            if all(np.hypot(*image(p - q)[:2]) >= 1.0 for q in plugs):
                plugs.append(p)
        base = np.vstack([base, plugs])
    raise RuntimeError(f"the base still has exits after {max_rounds} rounds of plugs "
                       f"({base.shape[0] - n0} grains): geometry.base_thickness is too thin "
                       "for a closed base")


def base_exits(base: np.ndarray, Lx: float, Ly: float, h: float = 0.05) -> np.ndarray:
    """Where a flowing grain (diameter 1 d) could pass down through a frozen base: the (k, 3)
    points at the base's bottom (z = 0) that a grain's centre can reach from above it while
    keeping at least 1 - h d from every base grain's centre [d].

    The free space of a grain's centre is voxelised (voxels about h wide, periodic in x and y);
    a voxel is free at 1 - h d from every centre, so that every path with a clearance of 1 d
    runs through face-adjacent free voxels (no passage is missed; a narrower one may be
    reported). The exits are the free voxels of the plane z = 0 in the component of the space
    above it that holds the top, which no base grain reaches.
    """
    from scipy import ndimage
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    nx, ny = max(int(math.ceil(Lx / h)), 1), max(int(math.ceil(Ly / h)), 1)
    hx, hy = Lx / nx, Ly / ny
    top = float(base[:, 2].max()) + 1.0 + h if base.size else 1.0
    nz = int(math.ceil(top / h)) + 1
    hz = top / (nz - 1)  # the planes z = 0 and z = top are voxel layers
    d2 = np.full((nx, ny, nz), np.inf, np.float32)
    rx, ry, rz = int(math.ceil(1 / hx)), int(math.ceil(1 / hy)), int(math.ceil(1 / hz))
    for cx, cy, cz in base:  # one stamp per base grain: set-up, not a hot path
        i0, j0, k0 = int(cx // hx), int(cy // hy), int(cz // hz)
        ii = np.arange(i0 - rx, i0 + rx + 2)
        jj = np.arange(j0 - ry, j0 + ry + 2)
        kk = np.arange(max(k0 - rz, 0), min(k0 + rz + 2, nz))
        ddx = (ii + 0.5) * hx - cx
        ddy = (jj + 0.5) * hy - cy
        ddz = kk * hz - cz
        r2 = ddx[:, None, None] ** 2 + ddy[None, :, None] ** 2 + ddz[None, None, :] ** 2
        sub = np.ix_(ii % nx, jj % ny, kk)
        d2[sub] = np.minimum(d2[sub], r2.astype(np.float32))
    free = d2 >= (1.0 - h) ** 2
    labels, n = ndimage.label(free)  # face-adjacent; the periodic faces joined below
    if n == 0:
        return np.zeros((0, 3))
    a = np.concatenate([labels[0].ravel(), labels[:, 0].ravel()])
    b = np.concatenate([labels[-1].ravel(), labels[:, -1].ravel()])
    both = (a > 0) & (b > 0)
    graph = coo_matrix((np.ones(int(both.sum())), (a[both], b[both])), shape=(n + 1, n + 1))
    comp = connected_components(graph, directed=False)[1]
    merged = comp[labels]
    top_label = merged[0, 0, -1]  # the top plane: all free, one component
    i, j = np.nonzero(free[:, :, 0] & (merged[:, :, 0] == top_label))
    return np.column_stack([(i + 0.5) * hx, (j + 0.5) * hy, np.zeros(i.size)])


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

    The base draws from ``run.base_seed``'s stream where it is set; the filling and the
    grains' velocities always draw what they draw after ``run.seed``'s own base.

    Returns the settled simulation (gravity still normal) and facts about the set-up. Call
    :func:`tilt` to start the flow.
    """
    g = cfg.geometry
    rng = np.random.default_rng(cfg.run.seed)
    own = cfg.run.base_seed is None or cfg.run.base_seed == cfg.run.seed
    base_rng = rng if own else np.random.default_rng(cfg.run.base_seed)
    base, n_plugged = make_base(g.Lx, g.Ly, g.base_thickness, base_rng, cfg.engine, cfg.run.dt)
    if not own:  # the pour draws what run.seed's own run draws after its base
        base_draws(g.Lx, g.Ly, rng)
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
        "base_plugs": float(n_plugged),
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
