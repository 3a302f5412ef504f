"""GPU loop skeletons (numba-cuda) for the same model: the contact law is ``model.pair_force``
compiled with ``cuda.jit(device=True)``; only the loops differ from ``cpu.py``.

One thread per grain computes its half-list row (force and torque per pair into ``pf``/``pt``,
the history in place); a second kernel gathers each grain's pairs, its own row (+) and the pairs
where it is second (-, through a transposed index) in a fixed order, and kicks and drifts it: no
atomics on forces, so results do not depend on scheduling. A grain that moved more than half the
skin sets a flag; the neighbour list is then rebuilt on the host (first version: the rebuild on
the GPU is still to come) and uploaded.

Runs under numba's CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``) for tests without a GPU.
"""

from __future__ import annotations

import numpy as np
from numba import cuda, njit

from ..model import interaction_range2, pair_force
from . import integrator

pair_force_gpu = cuda.jit(device=True)(pair_force)
_range2 = cuda.jit(device=True)(interaction_range2)
_half_kick = cuda.jit(device=True)(integrator.half_kick)
_drift_one = cuda.jit(device=True)(integrator.drift)
THREADS = 128


def available() -> bool:
    """True if a CUDA GPU (or the simulator) can be used."""
    try:
        return bool(cuda.is_available())
    except Exception:  # a missing driver raises on some installs
        return False


@cuda.jit
def _pairs(x, v, w, frozen, row_start, nbr, hist, pf, pt, Lbox, inv_L, params):
    i = cuda.grid(1)
    if i >= x.shape[0]:
        return
    rcut2 = _range2(params[5], params[7])
    for k in range(row_start[i], row_start[i + 1]):
        j = nbr[k]
        dx = x[i, 0] - x[j, 0]
        dy = x[i, 1] - x[j, 1]
        dz = x[i, 2] - x[j, 2]
        dx -= Lbox[0] * round(dx * inv_L[0])
        dy -= Lbox[1] * round(dy * inv_L[1])
        dz -= Lbox[2] * round(dz * inv_L[2])
        if dx * dx + dy * dy + dz * dz >= rcut2:
            for m in range(3):
                pf[k, m] = 0.0
                pt[k, m] = 0.0
                hist[k, m] = 0.0
            continue
        m_eff = 1.0 if (frozen[i] or frozen[j]) else 0.5
        r = pair_force_gpu(
            dx, dy, dz,
            v[i, 0] - v[j, 0], v[i, 1] - v[j, 1], v[i, 2] - v[j, 2],
            w[i, 0] + w[j, 0], w[i, 1] + w[j, 1], w[i, 2] + w[j, 2],
            hist[k, 0], hist[k, 1], hist[k, 2],
            m_eff, params[0], params[1], params[2], params[3], params[4], params[5],
            params[6], params[7], params[8], params[9],
        )  # fmt: skip
        for m in range(3):
            pf[k, m] = r[m]
            pt[k, m] = r[3 + m]
            hist[k, m] = r[6 + m]


@cuda.jit
def _gather_kick(x, v, w, f, t, frozen, row_start, rev_start, rev_pair, pf, pt, g, dt, mode,
                 x_ref, half_skin2, flag):  # fmt: skip
    # mode 0: gather only; 1: + half kick; 2: + half kick, half kick, drift (next step).
    i = cuda.grid(1)
    if i >= x.shape[0]:
        return
    f0 = f1 = f2 = t0 = t1 = t2 = 0.0
    for k in range(row_start[i], row_start[i + 1]):
        f0 += pf[k, 0]
        f1 += pf[k, 1]
        f2 += pf[k, 2]
        t0 += pt[k, 0]
        t1 += pt[k, 1]
        t2 += pt[k, 2]
    for q in range(rev_start[i], rev_start[i + 1]):
        k = rev_pair[q]
        f0 -= pf[k, 0]
        f1 -= pf[k, 1]
        f2 -= pf[k, 2]
        t0 += pt[k, 0]
        t1 += pt[k, 1]
        t2 += pt[k, 2]
    f[i, 0] = f0
    f[i, 1] = f1
    f[i, 2] = f2
    t[i, 0] = t0
    t[i, 1] = t1
    t[i, 2] = t2
    if mode == 0 or frozen[i]:
        return
    h = 0.5 * dt
    _half_kick(i, v, w, f0, f1, f2, t0, t1, t2, g, h)
    if mode == 2:
        # The next step's first half kick, separate so rounding matches unfused steps.
        _half_kick(i, v, w, f0, f1, f2, t0, t1, t2, g, h)
        if _drift_one(i, x, v, dt, x_ref, half_skin2):
            flag[0] = 1  # any writer sets the same value


@cuda.jit
def _kick_drift(x, v, w, f, t, frozen, g, dt, x_ref, half_skin2, flag):
    i = cuda.grid(1)
    if i >= x.shape[0] or frozen[i]:
        return
    _half_kick(i, v, w, f[i, 0], f[i, 1], f[i, 2], t[i, 0], t[i, 1], t[i, 2], g, 0.5 * dt)
    if _drift_one(i, x, v, dt, x_ref, half_skin2):
        flag[0] = 1


@njit(cache=True)
def reverse_index(n, row_start, nbr):
    """For each grain j, the pairs (i, j) with i < j in increasing i (a fixed gather order)."""
    rev_start = np.zeros(n + 1, np.int64)
    for k in range(nbr.shape[0]):
        rev_start[nbr[k] + 1] += 1
    for j in range(n):
        rev_start[j + 1] += rev_start[j]
    fill = rev_start[:-1].copy()
    rev_pair = np.empty(nbr.shape[0], np.int64)
    for i in range(n):
        for k in range(row_start[i], row_start[i + 1]):
            j = nbr[k]
            rev_pair[fill[j]] = k
            fill[j] += 1
    return rev_start, rev_pair


class CudaEngine:
    """Runs a :class:`~chuteflow.engine.simulation.Simulation` on the GPU.

    The state stays on the device between ``run`` calls; the host copy is refreshed at the end of
    each (the samplers read it) and at every list rebuild (done on the host, then uploaded). The
    device copy is uploaded again only when the host state changed (``Simulation.host_changed``).
    """

    def __init__(self, sim) -> None:  # a Simulation (not imported: it imports this module)
        if not available():
            raise RuntimeError(
                "device 'cuda': no CUDA GPU or driver found (pip install 'chuteflow[cuda]' on a "
                "machine with an NVIDIA GPU; NUMBA_ENABLE_CUDASIM=1 runs the simulator)"
            )
        self.sim = sim
        self._version = -1  # the host state version on the device

    def _upload(self) -> None:
        self._version = getattr(self.sim, "_host_version", 0)
        s = self.sim.s
        rev_start, rev_pair = reverse_index(self.sim.n, s["row_start"], s["nbr"])
        p = s["nbr"].shape[0]
        keys = ("x", "v", "w", "f", "t", "frozen", "row_start", "nbr", "hist", "x_ref")
        self.d = {k: cuda.to_device(np.ascontiguousarray(s[k])) for k in keys}
        self.d["rev_start"] = cuda.to_device(rev_start)
        self.d["rev_pair"] = cuda.to_device(rev_pair)
        self.d["pf"] = cuda.device_array((max(p, 1), 3))
        self.d["pt"] = cuda.device_array((max(p, 1), 3))
        self.d["flag"] = cuda.to_device(np.zeros(1, np.int32))
        sim = self.sim
        consts = {"Lbox": sim._Lbox, "inv_L": sim._inv_L, "params": sim._params, "g": sim.gravity}
        self.c = {k: cuda.to_device(a) for k, a in consts.items()}

    def _download(self) -> None:
        for k in ("x", "v", "w", "f", "t", "hist"):
            self.sim.s[k] = self.d[k].copy_to_host()

    def _launch(self, kernel, *args) -> None:
        n = self.sim.n
        kernel[(n + THREADS - 1) // THREADS, THREADS](*args)

    def _pairs(self) -> None:
        d, c = self.d, self.c
        self._launch(_pairs, d["x"], d["v"], d["w"], d["frozen"], d["row_start"], d["nbr"],
                     d["hist"], d["pf"], d["pt"], c["Lbox"], c["inv_L"], c["params"])  # fmt: skip

    def _gather(self, mode: int) -> None:
        d, c, sim = self.d, self.c, self.sim
        self._launch(_gather_kick, d["x"], d["v"], d["w"], d["f"], d["t"], d["frozen"],
                     d["row_start"], d["rev_start"], d["rev_pair"], d["pf"], d["pt"], c["g"],
                     sim.dt, mode, d["x_ref"], sim._half_skin2, d["flag"])  # fmt: skip

    def _needs_rebuild(self) -> bool:
        flag = self.d["flag"].copy_to_host()
        if flag[0]:
            self.d["flag"].copy_to_device(np.zeros(1, np.int32))
            return True
        return False

    def _rebuild(self) -> None:
        self._download()
        self.sim._rebuild()
        self._upload()

    def run(self, steps: int) -> None:
        """``steps`` velocity-Verlet steps, the same scheme as ``cpu.advance``."""
        if steps <= 0:
            return
        if self._version != getattr(self.sim, "_host_version", 0):
            self._upload()  # the host state changed since the last run (gravity, a rebuild)
        d, c, sim = self.d, self.c, self.sim
        self._launch(_kick_drift, d["x"], d["v"], d["w"], d["f"], d["t"], d["frozen"], c["g"],
                     sim.dt, d["x_ref"], sim._half_skin2, d["flag"])  # fmt: skip
        for s in range(steps):
            if self._needs_rebuild():
                self._rebuild()
                d = self.d
            self._pairs()
            self._gather(1 if s == steps - 1 else 2)
            sim.step += 1
        self._download()
