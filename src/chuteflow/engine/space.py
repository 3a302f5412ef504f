"""Displacements under periodic boundaries (the minimum image): ``min_image`` for every CPU
kernel, ``min_image_plain`` (the same with Python's round, which rounds half to even as
np.rint does) for the GPU's device functions."""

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


def min_image_plain(x, i, j, Lbox, inv_L):
    """r_i - r_j [d] by the minimum image; ``Lbox``/``inv_L`` are 0 on open sides."""
    dx = x[i, 0] - x[j, 0]
    dy = x[i, 1] - x[j, 1]
    dz = x[i, 2] - x[j, 2]
    dx -= Lbox[0] * round(dx * inv_L[0])
    dy -= Lbox[1] * round(dy * inv_L[1])
    dz -= Lbox[2] * round(dz * inv_L[2])
    return dx, dy, dz
