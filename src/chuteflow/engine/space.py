"""Displacements under periodic boundaries (the minimum image): ``min_image`` for every CPU
kernel, ``min_image_plain`` (the same with Python's round, which rounds half to even as
np.rint does) for the GPU's device functions, and ``Space``, the box they are used with."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True, eq=False)
class Space:
    """The box: side lengths ``box`` (Lx, Ly, 0) [d] and which of x, y, z are ``periodic`` (z
    never: the top is open). ``Lbox`` and ``inv_L`` are L and 1/L on periodic sides and 0 on
    open ones, the form every minimum-image kernel takes."""

    box: np.ndarray
    periodic: np.ndarray
    Lbox: np.ndarray
    inv_L: np.ndarray

    @classmethod
    def make(cls, box: Sequence[float], periodic: Sequence[bool]) -> Space:
        b = np.array([float(box[0]), float(box[1]), 0.0])
        p = np.array([bool(periodic[0]), bool(periodic[1]), False])
        Lbox = np.where(p, b, 0.0)
        inv_L = np.where(p, 1.0 / np.where(b > 0, b, 1.0), 0.0)
        return cls(b, p, Lbox, inv_L)

    def wrap(self, x: np.ndarray, image: np.ndarray) -> None:
        """Periodic sides of x back into [0, L), the crossings counted in ``image``."""
        _wrap(x, image, self.box, self.periodic)


@njit(cache=True)
def _wrap(x, image, box, periodic):
    # Compiled: numpy's column operations took a twentieth of a rebuild.
    for a in range(2):
        if periodic[a]:
            for i in range(x.shape[0]):
                shift = np.floor(x[i, a] / box[a])
                x[i, a] -= shift * box[a]
                image[i, a] += np.int64(shift)


@njit(cache=True, inline="always", error_model="numpy")
def min_image(x, i, j, Lbox, inv_L):
    """r_i - r_j [d] by the minimum image; ``Lbox``/``inv_L`` are 0 on open sides."""
    dx = x[i, 0] - x[j, 0]
    dy = x[i, 1] - x[j, 1]
    dz = x[i, 2] - x[j, 2]
    dx -= Lbox[0] * np.rint(dx * inv_L[0])
    dy -= Lbox[1] * np.rint(dy * inv_L[1])
    dz -= Lbox[2] * np.rint(dz * inv_L[2])
    return dx, dy, dz


def min_image_plain(x, i, j, Lbox, inv_L):
    """r_i - r_j [d] by the minimum image; ``Lbox``/``inv_L`` are 0 on open sides."""
    dx = x[i, 0] - x[j, 0]
    dy = x[i, 1] - x[j, 1]
    dz = x[i, 2] - x[j, 2]
    dx -= Lbox[0] * round(dx * inv_L[0])
    dy -= Lbox[1] * round(dy * inv_L[1])
    dz -= Lbox[2] * round(dz * inv_L[2])
    return dx, dy, dz
