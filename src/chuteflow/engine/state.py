"""The simulation state as typed arrays (jax-md's explicit state): the grains, and the half
neighbour list with the contact histories it carries. Both are in cell order, renumbered at
every list rebuild (``neighbor.rebuild``); ``Grains.tag`` holds each grain's original index."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numba import njit


@dataclass(eq=False)
class Grains:
    """Per-grain arrays (N rows), z up, d = m = 1 (SPEC §1).

    x [d] (periodic sides wrapped at rebuilds, free to drift out between them), v [sqrt(g d)],
    w [1/tau], f [m g] and t [m g d] (contact force and torque at x, gravity excluded), frozen
    (bool: never moved, a base), tag (original index, int64), image (periodic crossings, int64),
    x_ref (x at the last rebuild [d]) and u_ref (the mean flow's x velocity at that height then
    [sqrt(g d)], 0 for frozen grains), for the skin test (``skin``).
    """

    x: np.ndarray
    v: np.ndarray
    w: np.ndarray
    f: np.ndarray
    t: np.ndarray
    frozen: np.ndarray
    tag: np.ndarray
    image: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray

    @classmethod
    def new(cls, x: np.ndarray, v: np.ndarray, w: np.ndarray, frozen: np.ndarray) -> Grains:
        """Grains at rest in the order given (tags 0..N-1); frozen grains get v = w = 0."""
        n = x.shape[0]
        g = cls(
            x=np.ascontiguousarray(x, dtype=np.float64).copy(),
            v=np.ascontiguousarray(v, dtype=np.float64).copy(),
            w=np.ascontiguousarray(w, dtype=np.float64).copy(),
            f=np.zeros((n, 3)), t=np.zeros((n, 3)),
            frozen=np.ascontiguousarray(frozen, dtype=np.bool_).copy(),
            tag=np.arange(n, dtype=np.int64), image=np.zeros((n, 3), dtype=np.int64),
            x_ref=np.ascontiguousarray(x, dtype=np.float64).copy(), u_ref=np.zeros(n),
        )  # fmt: skip
        g.v[g.frozen] = 0.0
        g.w[g.frozen] = 0.0
        return g

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    @property
    def n(self) -> int:
        return int(self.x.shape[0])

    def unsort(self, a: np.ndarray) -> np.ndarray:
        """A per-grain array in the original order (row ``tag[i]`` gets ``a[i]``)."""
        out = np.empty_like(a)
        out[self.tag] = a
        return out


@dataclass(eq=False)
class PairList:
    """The half list in CSR form: row i holds the neighbours j > i (``nbr[row_start[i]:
    row_start[i+1]]``) within d + rc + skin, ``hist`` (pairs, 3) the tangential spring of each
    pair [d]. Derived from them (``neighbor.pair_list``): ``touch`` (uint8, 1 wherever the
    history is nonzero), ``wrap`` (uint8 per row: 1 if a pair of the row needs a periodic image) and
    ``chunk_start`` (the force chunks of ``neighbor.reach_chunks``). ``frame`` (2,): the skin
    test's frame of the rebuild that made the list, (shear [1/tau], base_speed [sqrt(g d)])
    (``skin``; zeros: the plain test)."""

    row_start: np.ndarray
    nbr: np.ndarray
    hist: np.ndarray
    touch: np.ndarray
    wrap: np.ndarray
    chunk_start: np.ndarray
    frame: np.ndarray

    @classmethod
    def empty(cls, n: int) -> PairList:
        """No pairs yet (before the first rebuild)."""
        z = np.zeros(0, np.int64)
        return cls(row_start=np.zeros(n + 1, np.int64), nbr=z, hist=np.zeros((0, 3)),
                   touch=np.zeros(0, np.uint8), wrap=np.zeros(n, np.uint8),
                   chunk_start=np.array([0, n], np.int64), frame=np.zeros(2))  # fmt: skip

    @property
    def npair(self) -> int:
        return int(self.nbr.shape[0])

    def history_changed(self) -> None:
        """Flag every pair whose history is nonzero (after the history was written): the CPU
        pass's flags must see every nonzero history."""
        self.touch = touch_flags(self.hist)


def touch_flags(hist: np.ndarray) -> np.ndarray:
    """The CPU pass's per-pair flags (uint8): 1 where the tangential history is nonzero (it
    may be 1 elsewhere too, never 0 where the history is not zero: ``cpu.pair_pass``)."""
    return _touch_flags(np.ascontiguousarray(hist, dtype=np.float64).reshape(-1, 3))


@njit(cache=True)
def _touch_flags(hist):
    # Compiled: at every rebuild, numpy's any(axis=1) took a tenth of the rebuild.
    out = np.empty(hist.shape[0], np.uint8)
    for k in range(hist.shape[0]):
        out[k] = (hist[k, 0] != 0.0) | (hist[k, 1] != 0.0) | (hist[k, 2] != 0.0)
    return out


def tile(grains: Grains, pairs: PairList, box: np.ndarray, nx: int,
         ny: int) -> tuple[Grains, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The state repeated nx x ny times along the periodic x and y (LAMMPS's ``replicate``).

    Copy c = ix * ny + iy is shifted by (ix Lx, iy Ly); its grains get tags c N + tag and
    image flags 0 (the wider box's unwrapped record starts here). Returns the grains and a
    pair list ``(row_start, nbr, hist)`` in which row c N + i holds copy c's pairs of grain
    i, each with its partner in the copy the pair's periodic image points to, the history
    unchanged (r_row - r_nbr, as before): not a half list in cell order, so the caller
    rebuilds (``neighbor.rebuild``, which carries the histories) before any force pass.
    """
    n, npair, L = grains.n, pairs.npair, np.asarray(box, dtype=np.float64)[:2]
    ix, iy = np.divmod(np.arange(nx * ny), ny)
    shift = np.zeros((nx * ny, 3))
    shift[:, 0], shift[:, 1] = ix * L[0], iy * L[1]

    def rep(a: np.ndarray) -> np.ndarray:
        return np.tile(a, (nx * ny,) + (1,) * (a.ndim - 1))

    tiled = Grains(
        x=(grains.x[None] + shift[:, None]).reshape(-1, 3),
        v=rep(grains.v), w=rep(grains.w), f=rep(grains.f), t=rep(grains.t),
        frozen=rep(grains.frozen),
        tag=(np.arange(nx * ny)[:, None] * n + grains.tag[None]).reshape(-1),
        image=np.zeros((nx * ny * n, 3), np.int64),
        x_ref=(grains.x_ref[None] + shift[:, None]).reshape(-1, 3), u_ref=rep(grains.u_ref),
    )  # fmt: skip
    # The periodic image each pair uses: r_i - r_j - s L is its minimum image, so copy
    # (ix, iy) of i meets copy (ix + sx, iy + sy) of j.
    row = np.repeat(np.arange(n), np.diff(pairs.row_start))
    s = np.rint((grains.x[row, :2] - grains.x[pairs.nbr, :2]) / L).astype(np.int64)
    jx = np.mod(ix[:, None] + s[None, :, 0], nx)
    jy = np.mod(iy[:, None] + s[None, :, 1], ny)
    nbr = ((jx * ny + jy) * n + pairs.nbr[None]).reshape(-1)
    row_start = np.empty(nx * ny * n + 1, np.int64)
    row_start[:-1] = (np.arange(nx * ny)[:, None] * npair + pairs.row_start[None, :-1]).reshape(-1)
    row_start[-1] = nx * ny * npair
    return tiled, row_start, nbr, rep(pairs.hist)
