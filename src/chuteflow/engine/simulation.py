"""The simulation state and its driver: one object whatever the grains or the backend.

``Simulation`` holds the grains in cell-sorted order (renumbered at every list rebuild) with their
original indices in ``tag``; the public arrays are always returned in the caller's original order.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numba
import numpy as np

from ..config import ConfigError, ContactConfig, EngineConfig
from ..files import atomic_savez
from . import cpu
from .integrator import INV_INERTIA
from .neighbor import (
    build_list,
    cell_grid,
    cell_sort,
    permute,
    reach_chunks,
    touch_flags,
    transfer_history,
    wrapped_rows,
)

_STATE_ARRAYS = (
    "x", "v", "w", "f", "t", "frozen", "tag", "image", "x_ref",
    "row_start", "nbr", "hist",
)  # fmt: skip
# Derived from the list at every rebuild and load (older checkpoints carry their own: ignored).
_LAYOUT_ARRAYS = ("chunk_start", "woff", "chunk_of", "first_chunk")


class BlowUpError(RuntimeError):
    """The integration became unphysical (NaN or an overlap above engine.max_overlap)."""


class Simulation:
    """A DEM system of monodisperse grains (d = 1, m = 1) under the contact law of SPEC §3.

    Build one with :meth:`from_grains`, advance it with :meth:`run`, read ``positions``,
    ``velocities``, ``angular_velocities``, ``forces`` and ``torques`` (numpy arrays of shape
    (N, 3), z up, in the order the grains were given). ``forces`` and ``torques`` are the contact
    forces [m g] and torques [m g d] at the current positions, gravity excluded.
    """

    def __init__(
        self,
        x: np.ndarray,
        v: np.ndarray,
        w: np.ndarray,
        frozen: np.ndarray,
        box: Sequence[float],
        periodic: Sequence[bool],
        gravity: Sequence[float],
        contact: ContactConfig,
        dt: float,
        engine: EngineConfig | None = None,
    ) -> None:
        self.contact = contact
        self.engine = engine or EngineConfig()
        self.dt = float(dt)
        self.gravity = np.asarray(gravity, dtype=np.float64).reshape(3).copy()
        self.box = np.array([box[0], box[1], 0.0], dtype=np.float64)
        self.periodic = np.array([bool(periodic[0]), bool(periodic[1]), False])
        self.step = 0
        self._rlist = 1.0 + contact.rc_value + self.engine.skin
        self.n_rebuilds = 0
        for a in range(2):
            if self.periodic[a] and self.box[a] < 3.0 * self._rlist:
                raise ConfigError(
                    f"box[{a}] = {self.box[a]:g} is too small for a periodic side: allowed "
                    f">= 3 (d + rc + skin) = {3.0 * self._rlist:.4g} d"
                )
        n = x.shape[0]
        self.s = {
            "x": np.ascontiguousarray(x, dtype=np.float64).copy(),
            "v": np.ascontiguousarray(v, dtype=np.float64).copy(),
            "w": np.ascontiguousarray(w, dtype=np.float64).copy(),
            "f": np.zeros((n, 3)),
            "t": np.zeros((n, 3)),
            "frozen": np.ascontiguousarray(frozen, dtype=np.bool_).copy(),
            "tag": np.arange(n, dtype=np.int64),
            "image": np.zeros((n, 3), dtype=np.int64),
            "row_start": np.zeros(n + 1, np.int64),
            "nbr": np.zeros(0, np.int64),
            "hist": np.zeros((0, 3)),
        }
        self.s["v"][self.s["frozen"]] = 0.0
        self.s["w"][self.s["frozen"]] = 0.0
        self._update_params()
        self._rebuild()
        self._compute_forces()

    # --- construction ----------------------------------------------------------------------

    @classmethod
    def from_grains(
        cls,
        positions: np.ndarray,
        velocities: np.ndarray | None = None,
        angular_velocities: np.ndarray | None = None,
        frozen: np.ndarray | None = None,
        box: Sequence[float] | None = None,
        periodic: Sequence[bool] = (True, True),
        gravity: Sequence[float] = (0.0, 0.0, -1.0),
        device: str = "cpu",
        **contact: float,
    ) -> Simulation:
        """A simulation of arbitrary grains of diameter 1 and mass 1.

        positions, velocities, angular_velocities: (N, 3) [d], [v0], [1/tau]; frozen: (N,) bool,
        grains that never move (a base). box: (Lx, Ly) [d], needed for periodic sides; x and y
        are periodic per ``periodic``, z is unbounded. gravity: acceleration [g].
        contact: the configuration's names kn, kt, gamma_n, gamma_t, mu, A, l, rc, coulomb_cap,
        dt, skin;
        those left out take the paper's defaults.
        """
        pos = np.asarray(positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] < 1:
            raise ConfigError(f"positions: expected shape (N, 3) with N >= 1, got {pos.shape}")
        n = pos.shape[0]

        def _arr(a: Any, name: str) -> np.ndarray:
            if a is None:
                return np.zeros((n, 3))
            a = np.asarray(a, dtype=np.float64)
            if a.shape != (n, 3):
                raise ConfigError(f"{name}: expected shape ({n}, 3), got {a.shape}")
            return a

        vel = _arr(velocities, "velocities")
        ang = _arr(angular_velocities, "angular_velocities")
        fr = np.zeros(n, bool) if frozen is None else np.asarray(frozen, dtype=bool)
        if fr.shape != (n,):
            raise ConfigError(f"frozen: expected shape ({n},), got {fr.shape}")
        for name, a in (("positions", pos), ("velocities", vel), ("angular_velocities", ang)):
            if not np.all(np.isfinite(a)):
                raise ConfigError(f"{name}: contains NaN or infinity")
        periodic = (bool(periodic[0]), bool(periodic[1]))
        if any(periodic) and box is None:
            raise ConfigError("box: (Lx, Ly) is required when a side is periodic")
        box = (0.0, 0.0) if box is None else (float(box[0]), float(box[1]))
        if device not in ("cpu", "cuda"):
            raise ConfigError(f"device: {device!r} (allowed: 'cpu', 'cuda')")
        dt = float(contact.pop("dt", 1e-4))
        engine_keys = {k: contact.pop(k) for k in ("skin", "max_overlap") if k in contact}
        engine_keys["device"] = device
        try:
            cc = ContactConfig(**contact)
            ec = EngineConfig(**engine_keys)
        except Exception as err:  # pydantic ValidationError: name the key
            from pydantic import ValidationError

            from ..config import _format_error

            if isinstance(err, ValidationError):
                raise ConfigError(_format_error(err)) from None
            raise
        tc = cc.collision_time(0.5)
        if not (0.0 < dt <= tc / 20.0):
            raise ConfigError(f"dt = {dt:g}: allowed 0 < dt <= t_c/20 = {tc / 20:.4g} tau")
        return cls(pos, vel, ang, fr, box, periodic, gravity, cc, dt, ec)

    # --- public arrays, in the caller's order -----------------------------------------------

    def _unsort(self, a: np.ndarray) -> np.ndarray:
        out = np.empty_like(a)
        out[self.s["tag"]] = a
        return out

    @property
    def n(self) -> int:
        return self._s["x"].shape[0]  # no device copy needed for the count

    @property
    def time(self) -> float:
        """Simulated time since the start [tau]."""
        return self.step * self.dt

    @property
    def positions(self) -> np.ndarray:
        """Positions [d], periodic sides wrapped into [0, L)."""
        x = self.s["x"].copy()
        for a in range(2):
            if self.periodic[a]:
                x[:, a] = np.mod(x[:, a], self.box[a])
        return self._unsort(x)

    @property
    def unwrapped_positions(self) -> np.ndarray:
        """Positions [d] with periodic crossings undone."""
        return self._unsort(self.s["x"] + self.s["image"] * self.box)

    @property
    def image_flags(self) -> np.ndarray:
        """Periodic images (N, 3) int: unwrapped = positions + image_flags * (Lx, Ly, 0)."""
        img = self.s["image"].copy()
        for a in range(2):
            if self.periodic[a]:
                img[:, a] += np.floor(self.s["x"][:, a] / self.box[a]).astype(np.int64)
        return self._unsort(img)

    @property
    def velocities(self) -> np.ndarray:
        return self._unsort(self.s["v"])

    @property
    def angular_velocities(self) -> np.ndarray:
        return self._unsort(self.s["w"])

    @property
    def forces(self) -> np.ndarray:
        return self._unsort(self.s["f"])

    @property
    def torques(self) -> np.ndarray:
        return self._unsort(self.s["t"])

    @property
    def frozen(self) -> np.ndarray:
        return self._unsort(self.s["frozen"])

    def set_gravity(self, gravity: Sequence[float]) -> None:
        """Change the gravitational acceleration [g], e.g. to tilt the chute (SPEC §5.3)."""
        self.gravity[:] = np.asarray(gravity, dtype=np.float64).reshape(3)
        self.host_changed()

    def set_contact(self, contact: ContactConfig, dt: float | None = None) -> None:
        """Another contact law (and time step) for the grains as they are, e.g. to continue a
        steady flow at another A or kn: positions, velocities and contact histories are kept,
        the list is rebuilt for the new range and the forces are those of the new law."""
        self.contact = contact
        if dt is not None:
            self.dt = float(dt)
        self._rlist = 1.0 + contact.rc_value + self.engine.skin
        self._update_params()
        self._rebuild()
        self._compute_forces()

    def host_changed(self) -> None:
        """Mark the host arrays as changed (a device backend then uploads them again); call it
        after writing to ``sim.s`` directly."""
        s = self.s  # bring a device state back first, so that no step is lost
        if "hist" in s:  # the CPU pass's flags must see every nonzero history
            s["touch"] = touch_flags(s["hist"])
        self._host_version = getattr(self, "_host_version", 0) + 1

    @property
    def device_engine(self):
        """The GPU engine holding this simulation's state (``engine.device = "cuda"`` after a
        first run), else None: samplers run their loops there when it is set."""
        eng = self.__dict__.get("_cuda")
        return eng if eng is not None and self.engine.device == "cuda" else None

    @property
    def s(self) -> dict[str, np.ndarray]:
        """The state arrays (cell order). On a device backend they are fetched from the device
        on first access after a run, so that samplers running on the device cost no copy."""
        eng = self.__dict__.get("_cuda")
        if eng is not None and eng.host_stale:
            eng.download()
        return self._s

    @s.setter
    def s(self, value: dict[str, np.ndarray]) -> None:
        self._s = value

    def kinetic_energy(self) -> tuple[float, float]:
        """(translational, rotational) kinetic energy of the flowing grains [m g d]."""
        mob = ~self.s["frozen"]
        v = self.s["v"][mob]
        w = self.s["w"][mob]
        return 0.5 * float(np.sum(v * v)), 0.5 / INV_INERTIA * float(np.sum(w * w))

    def contact_count(self) -> int:
        """Number of touching pairs (r < d) in the list."""
        s = self.s
        return int(cpu.touching_pairs(s["x"], s["row_start"], s["nbr"], self._Lbox, self._inv_L))

    # --- engine ------------------------------------------------------------------------------

    def _update_params(self) -> None:
        c = self.contact
        self._params = np.array(
            [c.kn, c.kt_value, c.gamma_n, c.gamma_t, c.mu, c.A, c.l, c.rc_value, self.dt,
             1.0 if c.coulomb_cap == "total" else 0.0],
            dtype=np.float64,
        )
        self._Lbox = np.where(self.periodic, self.box, 0.0)
        self._inv_L = np.where(self.periodic, 1.0 / np.where(self.box > 0, self.box, 1.0), 0.0)
        self._half_skin2 = (0.5 * self.engine.skin) ** 2
        self.host_changed()

    def _grid(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return cell_grid(self.box, self.periodic, self._rlist, x.min(axis=0), x.max(axis=0))

    def _rebuild(self) -> None:
        """Wrap, renumber in cell order, rebuild the list and carry the contact histories."""
        s = self.s
        x = s["x"]
        for a in range(2):
            if self.periodic[a]:
                shift = np.floor(x[:, a] / self.box[a])
                x[:, a] -= shift * self.box[a]
                s["image"][:, a] += shift.astype(np.int64)
        lo, inv_cs, ncell = self._grid(x)
        order, cell_start, cell_sorted = cell_sort(x, lo, inv_cs, ncell)
        for key in ("x", "v", "w", "f", "t", "frozen", "tag", "image"):
            s[key] = permute(s[key], order)
        new_of_old = np.empty_like(order)
        new_of_old[order] = np.arange(order.shape[0])
        row_start, nbr, s["scratch"] = build_list(
            s["x"], s["frozen"], cell_sorted, cell_start, ncell, self.periodic,
            self._Lbox, self._inv_L, self._rlist, s.get("scratch"),
        )  # fmt: skip
        hist = np.zeros((nbr.shape[0], 3))
        if s["nbr"].shape[0]:
            transfer_history(s["row_start"], s["nbr"], s["hist"], new_of_old, row_start, nbr,
                             hist)  # fmt: skip
        self._adopt_list(row_start, nbr, hist)
        s["x_ref"] = s["x"].copy()
        self.n_rebuilds += 1
        self.host_changed()

    def _adopt_list(self, row_start: np.ndarray, nbr: np.ndarray, hist: np.ndarray) -> None:
        """Take a new half list (and its histories): the CPU's force chunks follow it."""
        s = self.s
        s.update(row_start=row_start, nbr=nbr, hist=hist,
                 touch=touch_flags(hist),
                 wrap=wrapped_rows(s["x"], row_start, nbr, self._Lbox, self._inv_L),
                 chunk_start=reach_chunks(self.n, row_start, nbr))  # fmt: skip
        if s.get("acc") is None or s["acc"].shape[0] != self.n:
            s["acc"] = np.zeros((self.n, 12))  # zero between steps (pair_pass clears it)

    def _compute_forces(self) -> None:
        """Forces and torques at the current state, the contact histories held (dt = 0): as at
        LAMMPS's set-up, only the steps advance the tangential springs."""
        s = self.s
        held = self._params.copy()
        held[8] = 0.0
        nt = numba.get_num_threads()
        owner = cpu.chunk_owners(s["row_start"], s["chunk_start"], s["touch"], nt)
        cpu.pair_pass(s["x"], s["v"], s["w"], s["f"], s["t"], s["frozen"], s["row_start"],
                      s["nbr"], s["hist"], s["touch"], s["wrap"], s["chunk_start"], owner,
                      s["acc"], self._Lbox, self._inv_L, held, self.gravity, cpu.GATHER_ONLY,
                      s["x_ref"], self._half_skin2, nt,
                      cpu.pass_scratch(s["row_start"], s["chunk_start"], nt))  # fmt: skip

    def run(self, steps: int, threads: int | None = None) -> Simulation:
        """Advance ``steps`` velocity-Verlet steps (SPEC §4). Returns self."""
        steps = int(steps)
        if steps < 0:
            raise ConfigError(f"steps = {steps}: allowed >= 0")
        nthreads = threads if threads is not None else self.engine.threads
        if nthreads:
            numba.set_num_threads(min(int(nthreads), numba.config.NUMBA_NUM_THREADS))
        if self.engine.device == "cuda":
            if getattr(self, "_cuda", None) is None:
                from .cuda import CudaEngine

                self._cuda = CudaEngine(self)
            self._cuda.run(steps)
            return self
        done = 0
        first_drift = True
        while done < steps:
            s = self.s
            k, mid = cpu.advance(
                s["x"], s["v"], s["w"], s["f"], s["t"], s["frozen"], s["row_start"], s["nbr"],
                s["hist"], s["touch"], s["wrap"], s["chunk_start"], s["acc"], self._Lbox,
                self._inv_L, self._params, self.gravity, s["x_ref"], self._half_skin2, steps - done,
                first_drift, numba.get_num_threads(),
            )  # fmt: skip
            done += k
            self.step += k
            if mid:
                self._rebuild()
                first_drift = False
            else:
                first_drift = True
        return self

    def check(self) -> None:
        """Raise :class:`BlowUpError` with a diagnosis if the state is unphysical."""
        s = self.s
        bad = ~np.isfinite(s["x"]).all(axis=1) | ~np.isfinite(s["v"]).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise BlowUpError(
                f"step {self.step} (t = {self.time:.4f} tau): {int(bad.sum())} grains have NaN "
                f"or infinite position/velocity (first: grain {int(s['tag'][i])}). Reduce "
                f"run.dt (now {self.dt:g}) or check the contact parameters."
            )
        ov = cpu.max_overlap(s["x"], s["row_start"], s["nbr"], self._Lbox, self._inv_L)
        i = int(np.argmax(ov)) if ov.size else 0
        if ov.size and ov[i] > self.engine.max_overlap:
            vmax = float(np.sqrt((s["v"] ** 2).sum(axis=1)).max())
            raise BlowUpError(
                f"step {self.step} (t = {self.time:.4f} tau): overlap {ov[i]:.4f} d at grain "
                f"{int(s['tag'][i])} (z = {s['x'][i, 2]:.2f}) exceeds engine.max_overlap = "
                f"{self.engine.max_overlap:g} d; largest speed {vmax:.3g} v0. A stiffer kn, a "
                f"smaller dt (now {self.dt:g}) or a gentler start may help."
            )

    # --- checkpoints ---------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit-identically, as numpy arrays."""
        d: dict[str, Any] = {k: self.s[k] for k in _STATE_ARRAYS}
        d.update(
            step=np.int64(self.step),
            gravity=self.gravity,
            box=self.box,
            periodic=self.periodic,
            dt=np.float64(self.dt),
            n_rebuilds=np.int64(self.n_rebuilds),
            contact_json=np.array(self.contact.model_dump_json()),
            engine_json=np.array(self.engine.model_dump_json()),
        )
        return d

    def save(self, path: str | Path, **extra: Any) -> None:
        """Write the state (and ``extra`` arrays) atomically to an ``.npz`` file."""
        atomic_savez(Path(path), **self.state_dict(), **extra)

    @classmethod
    def load(cls, path: str | Path) -> tuple[Simulation, dict[str, np.ndarray]]:
        """Restore a saved state; returns the simulation and the file's extra arrays."""
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        sim = cls.__new__(cls)
        sim.contact = ContactConfig.model_validate_json(str(data.pop("contact_json")))
        sim.engine = EngineConfig.model_validate_json(str(data.pop("engine_json")))
        sim.dt = float(data.pop("dt"))
        sim.step = int(data.pop("step"))
        sim.n_rebuilds = int(data.pop("n_rebuilds"))
        sim.gravity = data.pop("gravity").astype(np.float64)
        sim.box = data.pop("box").astype(np.float64)
        sim.periodic = data.pop("periodic").astype(bool)
        sim._rlist = 1.0 + sim.contact.rc_value + sim.engine.skin
        sim.s = {k: np.ascontiguousarray(data.pop(k)) for k in _STATE_ARRAYS}
        for k in _LAYOUT_ARRAYS:
            data.pop(k, None)
        sim._update_params()
        sim._adopt_list(sim.s["row_start"], sim.s["nbr"], sim.s["hist"])
        return sim, data

