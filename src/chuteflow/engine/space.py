"""Displacements under periodic boundaries (the minimum image), for every CPU kernel."""

import numpy as np
from numba import njit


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
