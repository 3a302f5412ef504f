"""The simulation: its state, its backend and its checkpoints, whatever the grains or the device.

``Simulation`` holds the grains in cell-sorted order (renumbered at every list rebuild) with their
original indices in ``grains.tag``; the public arrays are always in the caller's original order.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numba
import numpy as np

from ..config import ConfigError, ContactConfig, EngineConfig, check_box, dt_problem, validated
from ..constants import INV_INERTIA
from ..files import atomic_savez
from ..model import law_params
from . import cpu
from .backend import Backend, CpuBackend
from .neighbor import pair_list, rebuild
from .skin import FIXED_FRAME
from .space import Space
from .state import Grains, PairList, tile


def make_backend(sim: Simulation) -> Backend:
    """The backend ``sim.engine.device`` names."""
    if sim.engine.device == "cuda":
        from .cuda import CudaBackend  # numba.cuda only where a GPU is asked for

        return CudaBackend(sim)
    return CpuBackend(sim)


class BlowUpError(RuntimeError):
    """The integration became unphysical (NaN or an overlap above engine.max_overlap)."""


class Simulation:
    """A DEM system of monodisperse grains (d = 1, m = 1) under the contact law of SPEC §3.

    Build one with :meth:`from_grains` (or from the arrays with the constructor), advance it
    with :meth:`run`, read ``positions``, ``velocities``, ``angular_velocities``, ``forces`` and
    ``torques`` (numpy arrays of shape (N, 3), z up, in the order the grains were given).
    ``forces`` and ``torques`` are the contact forces [m g] and torques [m g d] at the current
    positions, gravity excluded.

    The state is ``grains`` (:class:`~.state.Grains`) and ``pairs`` (:class:`~.state.PairList`),
    in cell order; ``backend`` (:class:`~.backend.Backend`) is where it advances, fixed by
    ``engine.device`` when the simulation is made. Code that writes to ``grains`` or ``pairs``
    calls :meth:`host_changed` afterwards.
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
        *,
        restore: tuple[Grains, PairList, int, int] | None = None,
    ) -> None:
        """The grains (x, v, w: (N, 3), frozen: (N,)) in a box with the law ``contact`` and
        time step dt [tau]. ``restore = (grains, pairs, step, n_rebuilds)`` continues a saved
        state (:meth:`load`) instead: x, v, w and frozen are then ignored."""
        self._contact = contact
        self._engine = engine or EngineConfig()
        self._dt = float(dt)
        self.gravity = np.asarray(gravity, dtype=np.float64).reshape(3).copy()
        self.space = Space.make(box, periodic)
        check_box(self.space.box, self.space.periodic, contact, self.engine)
        self._law_changed()
        if restore is None:
            self._grains = Grains.new(x, v, w, frozen)
            self._pairs = PairList.empty(self._grains.n)
            self.step = 0
            self.n_rebuilds = 0
        else:
            self._grains, self._pairs, self.step, self.n_rebuilds = restore
        self.ref_step = self.step  # the step whose positions the list was built at (skin)
        self.backend: Backend = make_backend(self)
        if restore is None:
            self.backend.rebuild()
            self.backend.compute_forces()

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
        dt, skin, skin_frame; those left out take the paper's defaults.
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
        dt = float(contact.pop("dt", 1e-4))
        engine_keys = {k: contact.pop(k) for k in ("skin", "max_overlap", "skin_frame")
                       if k in contact}  # fmt: skip
        engine_keys["device"] = device
        cc = validated(ContactConfig, contact)
        ec = validated(EngineConfig, engine_keys)
        problem = dt_problem(cc, dt, "dt")
        if problem:
            raise ConfigError(problem)
        return cls(pos, vel, ang, fr, box, periodic, gravity, cc, dt, ec)

    def replicate(self, nx: int, ny: int, kick: float = 0.0, seed: int = 0) -> Simulation:
        """This state tiled nx x ny times along the periodic x and y, as a new simulation
        (LAMMPS's ``replicate``): a wider bed that is already in the state this one reached,
        velocities, spins and contact histories included. Grain c N + i (tag) is copy c's
        grain i, copy c = ix * ny + iy lying at (ix Lx, iy Ly).

        Exact copies stay in step until round-off parts them; ``kick`` [sqrt(g d)] adds a
        Gaussian velocity of that rms per component to every flowing grain (seeded) so that
        they part at once. The clock and the law carry over.
        """
        nx, ny = int(nx), int(ny)
        if nx < 1 or ny < 1:
            raise ConfigError(f"replicate: nx = {nx}, ny = {ny}: allowed >= 1")
        for a, k in ((0, nx), (1, ny)):
            if k > 1 and not self.periodic[a]:
                raise ConfigError(f"replicate: side {'xy'[a]} is not periodic; only periodic "
                                  "sides can be tiled")  # fmt: skip
        if kick < 0 or not np.isfinite(kick):
            raise ConfigError(f"replicate: kick = {kick}: allowed >= 0")
        g, p = self.grains, self.pairs
        tiled, row_start, nbr, hist = tile(g, p, self.box, nx, ny)
        if kick > 0:
            mob = ~tiled.frozen
            noise = np.random.default_rng(seed).normal(0.0, kick, (int(mob.sum()), 3))
            tiled.v[mob] += noise
        space = Space.make((self.box[0] * nx, self.box[1] * ny), self.periodic[:2])
        pairs = PairList(row_start=row_start, nbr=nbr, hist=hist,
                         touch=np.zeros(nbr.shape[0], np.uint8),
                         wrap=np.zeros(tiled.n, np.uint8),
                         chunk_start=np.array([0, tiled.n], np.int64),
                         frame=FIXED_FRAME)  # fmt: skip
        # Into cell order, the histories carried to the half list (and their signs with it).
        tiled, pairs, _ = rebuild(tiled, pairs, space, self.list_range,
                                  shear=self.engine.skin_frame == "shear")  # fmt: skip
        sim = Simulation(tiled.x, tiled.v, tiled.w, tiled.frozen, space.box, space.periodic,
                         self.gravity, self.contact, self.dt, self.engine,
                         restore=(tiled, pairs, self.step, self.n_rebuilds))  # fmt: skip
        if kick > 0:  # the forces' damping terms see the new velocities
            sim.backend.compute_forces()
        return sim

    # --- the state ---------------------------------------------------------------------------

    @property
    def grains(self) -> Grains:
        """The per-grain arrays (cell order), brought from the backend first if they lag."""
        self.backend.to_host()
        return self._grains

    @grains.setter
    def grains(self, value: Grains) -> None:
        self._grains = value

    @property
    def pairs(self) -> PairList:
        """The neighbour list and contact histories (cell order), as ``grains``."""
        self.backend.to_host()
        return self._pairs

    @pairs.setter
    def pairs(self, value: PairList) -> None:
        self._pairs = value

    def host_changed(self) -> None:
        """Mark the host state as changed (a device backend then uploads it again); call it
        after writing to ``grains`` or ``pairs`` directly."""
        self.pairs.history_changed()
        self.backend.host_changed()

    # --- public arrays, in the caller's order -----------------------------------------------

    @property
    def n(self) -> int:
        return self._grains.n  # no device copy needed for the count

    @property
    def box(self) -> np.ndarray:
        """(Lx, Ly, 0) [d]."""
        return self.space.box

    @property
    def periodic(self) -> np.ndarray:
        """Which of x, y, z are periodic (z never)."""
        return self.space.periodic

    @property
    def time(self) -> float:
        """Simulated time since the start [tau]."""
        return self.step * self.dt

    @property
    def positions(self) -> np.ndarray:
        """Positions [d], periodic sides wrapped into [0, L)."""
        g = self.grains
        x = g.x.copy()
        for a in range(2):
            if self.periodic[a]:
                x[:, a] = np.mod(x[:, a], self.box[a])
        return g.unsort(x)

    @property
    def image_flags(self) -> np.ndarray:
        """Periodic images (N, 3) int: unwrapped = positions + image_flags * (Lx, Ly, 0)."""
        g = self.grains
        img = g.image.copy()
        for a in range(2):
            if self.periodic[a]:
                img[:, a] += np.floor(g.x[:, a] / self.box[a]).astype(np.int64)
        return g.unsort(img)

    @property
    def velocities(self) -> np.ndarray:
        return self.grains.unsort(self.grains.v)

    @property
    def angular_velocities(self) -> np.ndarray:
        return self.grains.unsort(self.grains.w)

    @property
    def forces(self) -> np.ndarray:
        return self.grains.unsort(self.grains.f)

    @property
    def torques(self) -> np.ndarray:
        return self.grains.unsort(self.grains.t)

    @property
    def frozen(self) -> np.ndarray:
        return self.grains.unsort(self.grains.frozen)

    def set_gravity(self, gravity: Sequence[float]) -> None:
        """Change the gravitational acceleration [g], e.g. to tilt the chute (SPEC §5.3)."""
        self.backend.to_host()  # a device state comes back before the host one changes
        self.gravity[:] = np.asarray(gravity, dtype=np.float64).reshape(3)
        self.host_changed()

    def set_contact(self, contact: ContactConfig, dt: float | None = None, *,
                    engine: EngineConfig | None = None) -> None:  # fmt: skip
        """Another contact law (and time step, and engine settings such as the skin) for the
        grains as they are, e.g. to continue a steady flow at another A or kn: positions,
        velocities and contact histories are kept, the list is rebuilt for the new range and
        the forces are those of the new law. The device stays the one chosen at the start."""
        if engine is not None and engine.device != self.engine.device:
            raise ConfigError(f"engine.device: the simulation runs on {self.engine.device!r}; "
                              "the device is chosen once, when the simulation is made")  # fmt: skip
        dt = self.dt if dt is None else float(dt)
        problem = dt_problem(contact, dt, "dt")
        if problem:
            raise ConfigError(problem)
        engine = engine or self.engine
        check_box(self.space.box, self.space.periodic, contact, engine)
        self.backend.to_host()
        self._contact, self._dt, self._engine = contact, dt, engine
        self._law_changed()
        self.backend.rebuild()
        self.backend.compute_forces()

    def kinetic_energy(self) -> tuple[float, float]:
        """(translational, rotational) kinetic energy of the flowing grains [m g d]."""
        g = self.grains
        mob = ~g.frozen
        v = g.v[mob]
        w = g.w[mob]
        return 0.5 * float(np.sum(v * v)), 0.5 / INV_INERTIA * float(np.sum(w * w))

    def contact_count(self) -> int:
        """Number of touching pairs (r < d) in the list."""
        g, p = self.grains, self.pairs
        return int(cpu.touching_pairs(g.x, p.row_start, p.nbr, self.space.Lbox,
                                      self.space.inv_L))  # fmt: skip

    # --- engine ------------------------------------------------------------------------------

    # Read-only: the kernels' parameters, the list's range and the backend are made from them,
    # so another law, time step, skin or device comes through set_contact or load.
    @property
    def contact(self) -> ContactConfig:
        """The contact law (another one: :meth:`set_contact`)."""
        return self._contact

    @property
    def dt(self) -> float:
        """The time step [tau] (another one: :meth:`set_contact`)."""
        return self._dt

    @property
    def engine(self) -> EngineConfig:
        """The engine settings. The backend was made for their device: another device or skin
        comes with :meth:`load` (a saved state), another skin also with :meth:`set_contact`."""
        return self._engine

    def _law_changed(self) -> None:
        self.params = law_params(self.contact, self.dt)  # the kernels' array (model.P_*)
        self.reach = 1.0 + self.contact.rc_value  # r_int: the law's reach [d]
        self.list_range = self.reach + self.engine.skin  # [d]

    def run(self, steps: int, threads: int | None = None) -> Simulation:
        """Advance ``steps`` velocity-Verlet steps (SPEC §4). Returns self."""
        steps = int(steps)
        if steps < 0:
            raise ConfigError(f"steps = {steps}: allowed >= 0")
        nthreads = threads if threads is not None else self.engine.threads
        if nthreads:
            numba.set_num_threads(min(int(nthreads), numba.config.NUMBA_NUM_THREADS))
        if steps:
            self.backend.advance(steps)
        return self

    def check(self) -> None:
        """Raise :class:`BlowUpError` with a diagnosis if the state is unphysical."""
        g, p = self.grains, self.pairs
        bad = ~np.isfinite(g.x).all(axis=1) | ~np.isfinite(g.v).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise BlowUpError(
                f"step {self.step} (t = {self.time:.4f} tau): {int(bad.sum())} grains have NaN "
                f"or infinite position/velocity (first: grain {int(g.tag[i])}). Reduce "
                f"run.dt (now {self.dt:g}) or check the contact parameters."
            )
        if g.frozen.any() and self.gravity[2] < 0:
            # Below every frozen grain by more than a diameter, falling: through a hole in the
            # rough base (SPEC §2), never to come back. Its KE would grow without end.
            floor = float(g.x[g.frozen, 2].min())
            lost = ~g.frozen & (g.x[:, 2] < floor - 1.0)
            if lost.any():
                i = int(np.flatnonzero(lost)[0])
                raise BlowUpError(
                    f"step {self.step} (t = {self.time:.4f} tau): {int(lost.sum())} "
                    f"grain{'s' if lost.sum() > 1 else ''} fell through the base (first: "
                    f"grain {int(g.tag[i])} at z = {g.x[i, 2]:.2f}, "
                    f"the base's lowest grain at z = {floor:.2f}): the base has a hole. Bases "
                    "made by chuteflow.setup.make_base are closed (setup.plug_base); make the "
                    "chute again from rest."
                )
        ov = cpu.max_overlap(g.x, p.row_start, p.nbr, self.space.Lbox, self.space.inv_L)
        i = int(np.argmax(ov)) if ov.size else 0
        if ov.size and ov[i] > self.engine.max_overlap:
            vmax = float(np.sqrt((g.v**2).sum(axis=1)).max())
            raise BlowUpError(
                f"step {self.step} (t = {self.time:.4f} tau): overlap {ov[i]:.4f} d at grain "
                f"{int(g.tag[i])} (z = {g.x[i, 2]:.2f}) exceeds engine.max_overlap = "
                f"{self.engine.max_overlap:g} d; largest speed {vmax:.3g} v0. A stiffer kn, a "
                f"smaller dt (now {self.dt:g}) or a gentler start may help."
            )

    # --- checkpoints ---------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit-identically, as numpy arrays."""
        g, p = self.grains, self.pairs
        d: dict[str, Any] = {k: getattr(g, k) for k in Grains.names()}
        d.update(row_start=p.row_start, nbr=p.nbr, hist=p.hist)
        d.update(
            step=np.int64(self.step),
            gravity=self.gravity,
            box=self.box,
            periodic=self.periodic,
            dt=np.float64(self.dt),
            n_rebuilds=np.int64(self.n_rebuilds),
            ref_step=np.int64(self.ref_step),
            frame=p.frame,
            contact_json=np.array(self.contact.model_dump_json()),
            engine_json=np.array(self.engine.model_dump_json()),
        )
        return d

    def save(self, path: str | Path, **extra: Any) -> None:
        """Write the state (and ``extra`` arrays) atomically to an ``.npz`` file."""
        atomic_savez(Path(path), **self.state_dict(), **extra)

    @classmethod
    def load(cls, path: str | Path, engine: EngineConfig | None = None,
             **changes: Any) -> tuple[Simulation, dict[str, np.ndarray]]:  # fmt: skip
        """Restore a saved state; returns the simulation and the file's extra arrays.

        ``engine`` replaces the saved engine settings, ``changes`` (``device="cuda"``,
        ``threads=2``) change some of them: the backend is made for the device they name, so
        a state saved on one device continues on another, and the list's range follows the
        skin."""
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        contact = ContactConfig.model_validate_json(str(data.pop("contact_json")))
        saved = EngineConfig.model_validate_json(str(data.pop("engine_json")))
        engine = validated(EngineConfig, {**(engine or saved).model_dump(), **changes})
        if "u_ref" not in data:  # saved before the shear frame: its list has the plain test
            data["u_ref"], data["frame"] = np.zeros(data["x"].shape[0]), FIXED_FRAME
        grains = Grains(**{k: np.ascontiguousarray(data.pop(k)) for k in Grains.names()})
        space = Space.make(data.pop("box"), data.pop("periodic").astype(bool))
        pairs = pair_list(grains.x, data.pop("row_start"), data.pop("nbr"), data.pop("hist"),
                          space, data.pop("frame"))  # fmt: skip
        step, n_rebuilds = int(data.pop("step")), int(data.pop("n_rebuilds"))
        ref_step = int(data.pop("ref_step", step))
        sim = cls(grains.x, grains.v, grains.w, grains.frozen, space.box, space.periodic,
                  data.pop("gravity"), contact, float(data.pop("dt")), engine,
                  restore=(grains, pairs, step, n_rebuilds))  # fmt: skip
        sim.ref_step = ref_step
        if engine.skin != saved.skin:  # the saved list reaches only the saved skin's range
            sim.backend.rebuild()  # the saved forces stay: they are the saved step's
        return sim, data
