"""Constants of the model shared by the modules (SPEC §1: d = m = g = 1)."""

import math

VERSION = "0.1.0"  # the package's (pyproject.toml's); chuteflow.__version__

RADIUS = 0.5  # grain radius [d]
V_GRAIN = math.pi / 6.0  # grain volume [d^3]
RHO_S = 6.0 / math.pi  # solid density [m / d^3]
INV_INERTIA = 10.0  # 1 / I for a solid sphere, I = m d^2 / 10 (SPEC §3)
DT_PER_COLLISION = 20  # a binary collision is resolved with at least this many steps (SPEC §4)
LIFETIME_RANGE = 1.01  # centres closer than this [d] are a contact for the lifetimes (SPEC §6)
# The relative change of the KE over the final window (2 sigma) that still counts as steady; the
# default of run.steady_tol.
STEADY_TOL = 0.05
