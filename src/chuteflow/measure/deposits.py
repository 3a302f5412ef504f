"""What one grain and one pair add to the profile bins (SPEC §6), written once as plain
functions: each backend compiles them around its own ``add(acc, b, m, value)`` (``acc[b, m] +=
value`` into a thread's partial sums on the CPU, ``cuda.atomic.add`` on the GPU) and keeps only
its loops over grains and pairs (``engine.cpu``, ``engine.cuda``). See ``measure.profiles`` for
the binning and the stress of eq. 8."""

import math

from ..constants import RADIUS, V_GRAIN

# Accumulator columns per bin: mass, momentum (3), kinetic tensor (6: xx yy zz xy xz yz), the
# contact stress r^a F^b (9, a-major), touching-pair ends, grain centres, and the contact
# stress's part from the normal forces alone, r^a (F.n) n^b (3: xx zz xz), of all pairs and of
# the pairs in the cohesive gap (not touching), and the touching contacts' fabric by their
# midpoint's bin: their count and the sums of n^a n^b of their unit normals (3: xx zz xz).
MASS, MOM, KIN, CON, NCON, NCEN, NOR, GAP, FAB = 0, 1, 4, 10, 19, 20, 21, 24, 27
NACC = 31
KIN_NAMES = ("xx", "yy", "zz", "xy", "xz", "yz")
KIN_IDX = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def slab_volume(zc, a, b):
    """Volume [d^3] of the grain at height zc between the planes z = a and z = b."""
    u1 = max(a - zc, -RADIUS)
    u2 = min(b - zc, RADIUS)
    if u2 <= u1:
        return 0.0
    return math.pi * (RADIUS * RADIUS * (u2 - u1) - (u2 * u2 * u2 - u1 * u1 * u1) / 3.0)


def branch_share(lo, hi, b, dz, b0, b1):
    """Share of bin b (of the bins b0..b1 it crosses) in a branch vector from height lo to hi:
    the length inside the bin over the whole (method of planes; a flat branch goes whole to its
    bin)."""
    if hi - lo < 1e-12:
        return 1.0 if b0 == b1 else 0.0
    return (min(hi, (b + 1) * dz) - max(lo, b * dz)) / (hi - lo)


def slab_row(zi, zlo, zhi, r2):
    """Whether grain i at height zi can have a contact (closer than sqrt(r2)) with its midpoint
    in the slab zlo <= z <= zhi: the midpoint lies within sqrt(r2) / 2 of zi, and the margin
    here is the whole sqrt(r2), so that rounding never leaves out a row that has one. Rows
    that cannot are skipped: a thin slab's scan then reads a slab's share of the list."""
    reach = math.sqrt(r2)
    return zlo - reach <= zi <= zhi + reach


def slab_contact(dx, dy, dz, zi, zlo, zhi, r2):
    """Whether a pair at separation (dx, dy, dz) = r_i - r_j, grain i at height zi, is a contact
    (closer than sqrt(r2)) with its midpoint in the slab zlo <= z <= zhi."""
    zm = zi - 0.5 * dz
    return dx * dx + dy * dy + dz * dz < r2 and zlo <= zm <= zhi


def make_grain_deposit(slab_volume_compiled, add):
    """Grain i's mass, momentum and kinetic tensor, shared between the bins it crosses by the
    exact sphere-slab volume, and its centre's count; frozen grains add nothing."""

    def grain_deposit(acc, i, x, v, frozen, dz, nbins):
        if frozen[i]:
            return
        zc = x[i, 2]
        b0 = max(int(math.floor((zc - RADIUS) / dz)), 0)
        b1 = min(int(math.floor((zc + RADIUS) / dz)), nbins - 1)
        for b in range(b0, b1 + 1):
            frac = slab_volume_compiled(zc, b * dz, (b + 1) * dz) / V_GRAIN
            if frac <= 0.0:
                continue
            add(acc, b, MASS, frac)
            add(acc, b, MOM, frac * v[i, 0])
            add(acc, b, MOM + 1, frac * v[i, 1])
            add(acc, b, MOM + 2, frac * v[i, 2])
            add(acc, b, KIN, frac * v[i, 0] * v[i, 0])  # in KIN_IDX order
            add(acc, b, KIN + 1, frac * v[i, 1] * v[i, 1])
            add(acc, b, KIN + 2, frac * v[i, 2] * v[i, 2])
            add(acc, b, KIN + 3, frac * v[i, 0] * v[i, 1])
            add(acc, b, KIN + 4, frac * v[i, 0] * v[i, 2])
            add(acc, b, KIN + 5, frac * v[i, 1] * v[i, 2])
        bc = int(math.floor(zc / dz))
        if 0 <= bc < nbins:
            add(acc, bc, NCEN, 1.0)

    return grain_deposit


def make_pair_deposit(contact_ij, min_image, branch_share_compiled, add):
    """Listed pair k = (i, nbr[k]): the contact law at the sampled state with the history held
    (dt = 0), its r_ij^a F_ij^b shared between the bins its branch vector crosses (eq. 8), the
    same for its normal force alone (apart for a pair in the gap), and, where the grains touch,
    its two ends counted for the coordination and its normal's n n in its midpoint's bin (the
    fabric)."""

    def pair_deposit(acc, i, k, x, v, w, frozen, nbr, hist, Lbox, inv_L, params, rcut2, dz,
                     nbins):  # fmt: skip
        j = nbr[k]
        dx, dy, dzz = min_image(x, i, j, Lbox, inv_L)
        rsq = dx * dx + dy * dy + dzz * dzz
        if rsq >= rcut2:
            return
        res = contact_ij(i, j, k, dx, dy, dzz, v, w, frozen, hist, params, 0.0)
        fx, fy, fz = res[0], res[1], res[2]
        zi = x[i, 2]  # the branch vector runs from z_j to z_i = z_j + dzz
        zj = zi - dzz
        lo = min(zi, zj)
        hi = max(zi, zj)
        fr = (fx * dx + fy * dy + fz * dzz) / rsq  # r^a F_n^b = fr r^a r^b
        touching = rsq < 1.0
        if touching:  # coordination by centre
            bc = int(math.floor(zi / dz))
            if 0 <= bc < nbins:
                add(acc, bc, NCON, 1.0)
            bc = int(math.floor(zj / dz))
            if 0 <= bc < nbins:
                add(acc, bc, NCON, 1.0)
            bc = int(math.floor(0.5 * (zi + zj) / dz))
            if 0 <= bc < nbins:
                add(acc, bc, FAB, 1.0)
                add(acc, bc, FAB + 1, dx * dx / rsq)
                add(acc, bc, FAB + 2, dzz * dzz / rsq)
                add(acc, bc, FAB + 3, dx * dzz / rsq)
        b0 = max(int(math.floor(lo / dz)), 0)
        b1 = min(int(math.floor(hi / dz)), nbins - 1)
        for b in range(b0, b1 + 1):
            frac = branch_share_compiled(lo, hi, b, dz, b0, b1)
            if frac <= 0.0:
                continue
            add(acc, b, CON, frac * dx * fx)
            add(acc, b, CON + 1, frac * dx * fy)
            add(acc, b, CON + 2, frac * dx * fz)
            add(acc, b, CON + 3, frac * dy * fx)
            add(acc, b, CON + 4, frac * dy * fy)
            add(acc, b, CON + 5, frac * dy * fz)
            add(acc, b, CON + 6, frac * dzz * fx)
            add(acc, b, CON + 7, frac * dzz * fy)
            add(acc, b, CON + 8, frac * dzz * fz)
            nxx, nzz, nxz = frac * fr * dx * dx, frac * fr * dzz * dzz, frac * fr * dx * dzz
            add(acc, b, NOR, nxx)
            add(acc, b, NOR + 1, nzz)
            add(acc, b, NOR + 2, nxz)
            if not touching:  # in the cohesive gap
                add(acc, b, GAP, nxx)
                add(acc, b, GAP + 1, nzz)
                add(acc, b, GAP + 2, nxz)

    return pair_deposit
