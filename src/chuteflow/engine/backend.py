"""Backends: where a simulation's steps and its samplers' loops run, chosen once when the
:class:`~chuteflow.engine.simulation.Simulation` is made (HOOMD's device). Each implements
:class:`Backend` around the same plain kernels (``model``, ``integrator``, ``neighbor``,
``measure.deposits``): :class:`CpuBackend` here, ``cuda.CudaBackend`` on a GPU."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

import numba
import numpy as np

from ..measure.deposits import MOM, NACC
from ..model import P_DT
from . import cpu
from .integrator import GATHER_ONLY
from .neighbor import rebuild

if TYPE_CHECKING:
    from .simulation import Simulation


class Backend(Protocol):
    """What a simulation asks of the machine that holds its state.

    The host arrays (``sim.grains``, ``sim.pairs``) are the state whenever host code reads them:
    a device backend copies its state back in ``to_host`` (called by the simulation on first
    access after ``advance``) and uploads it again after ``host_changed``."""

    name: str

    def advance(self, steps: int) -> None:
        """``steps`` velocity-Verlet steps (SPEC §4), list rebuilds included."""

    def rebuild(self) -> None:
        """Renumber the grains and rebuild the neighbour list now."""

    def to_host(self) -> None:
        """Bring the state into the host arrays if they are out of date."""

    @property
    def host_stale(self) -> bool:
        """True while the host arrays lag the backend's state."""

    def host_changed(self) -> None:
        """The host arrays were written: the backend's copy is out of date."""

    def compute_forces(self) -> None:
        """Forces and torques at the current state, the histories held (dt = 0)."""

    def new_sums(self, nbins: int, init: np.ndarray | None = None) -> Any:
        """A buffer for profile sums (nbins, NACC) where this backend accumulates them."""

    def add_profile_sums(self, sums: Any, dz: float, nbins: int,
                         momentum: tuple[np.ndarray, ...] = ()) -> None:  # fmt: skip
        """Add one sample of every grain's and pair's bin terms (``measure.deposits``) to
        ``sums``; the sample's own momentum per bin (nbins, 3) is copied to each array of
        ``momentum``."""

    def read_sums(self, sums: Any) -> np.ndarray:
        """The sums as a host array."""

    def slab_contacts(self, zlo: float, zhi: float, r2: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """Keys tag_lo * N + tag_hi of the listed pairs closer than sqrt(r2) whose midpoint is
        in zlo <= z <= zhi, the midpoints' heights [d] and the pairs' separations (M, 3) [d]
        (host, unsorted, in one order; a separation's sign follows the list's pair order)."""


def skin_constants(sim: Simulation) -> np.ndarray:
    """The skin test's constants (``cpu.skin_test``): skin, r_int [d] and the list's frame."""
    f = sim.pairs.frame
    return np.array([sim.engine.skin, sim.reach, f[0], f[1]])


class CpuBackend:
    """All CPU cores through Numba's threads (``engine.threads``, else Numba's default)."""

    name = "cpu"
    host_stale = False

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim
        self.list_scratch: np.ndarray | None = None  # the list scan's, reused between rebuilds
        self.acc = np.zeros((sim.n, 12))  # the pass's sums across slab ends, zero between steps

    def rebuild(self) -> None:
        sim = self.sim
        sim.grains, sim.pairs, self.list_scratch = rebuild(
            sim.grains, sim.pairs, sim.space, sim.list_range, self.list_scratch,
            shear=sim.engine.skin_frame == "shear",
        )
        sim.n_rebuilds += 1
        sim.ref_step = sim.step
        self.host_changed()  # the new list's touch flags are already its histories'

    def compute_forces(self) -> None:
        """Forces and torques at the current state, the contact histories held (dt = 0): as
        at LAMMPS's set-up, only the steps advance the tangential springs."""
        sim, g, p = self.sim, self.sim.grains, self.sim.pairs
        held = sim.params.copy()
        held[P_DT] = 0.0
        nt = numba.get_num_threads()
        owner = cpu.chunk_owners(p.row_start, p.chunk_start, p.touch, nt)
        cpu.pair_pass(g.x, g.v, g.w, g.f, g.t, g.frozen, p.row_start, p.nbr, p.hist, p.touch,
                      p.wrap, p.chunk_start, owner, self.acc, sim.space.Lbox, sim.space.inv_L,
                      held, sim.gravity, GATHER_ONLY, g.x_ref, g.u_ref, 0.0, 0.0, nt,
                      cpu.pass_scratch(p.row_start, p.chunk_start, nt))  # fmt: skip

    def advance(self, steps: int) -> None:
        sim = self.sim
        done = 0
        first_drift = True
        while done < steps:
            g, p, sp = sim.grains, sim.pairs, sim.space
            since = sim.step + (0 if first_drift else 1) - sim.ref_step  # drifts since the list
            k, mid = cpu.advance(
                g.x, g.v, g.w, g.f, g.t, g.frozen, p.row_start, p.nbr, p.hist, p.touch, p.wrap,
                p.chunk_start, self.acc, sp.Lbox, sp.inv_L, sim.params, sim.gravity, g.x_ref,
                g.u_ref, skin_constants(sim), since, steps - done, first_drift,
                numba.get_num_threads(),
            )  # fmt: skip
            done += k
            sim.step += k
            if mid:
                self.rebuild()
                sim.ref_step = sim.step + 1  # built at the next step's drifted positions
                first_drift = False
            else:
                first_drift = True

    def to_host(self) -> None:
        pass

    def host_changed(self) -> None:
        pass  # the host arrays are the state

    def new_sums(self, nbins: int, init: np.ndarray | None = None) -> np.ndarray:
        return np.zeros((nbins, NACC)) if init is None else np.array(init, dtype=np.float64)

    def add_profile_sums(self, sums: np.ndarray, dz: float, nbins: int,
                         momentum: tuple[np.ndarray, ...] = ()) -> None:  # fmt: skip
        sim, g, p = self.sim, self.sim.grains, self.sim.pairs
        one = np.zeros_like(sums)
        cpu.grain_sums(g.x, g.v, g.frozen, dz, nbins, one)
        for m in momentum:
            m[:] = one[:, MOM : MOM + 3]
        sums += one
        cpu.pair_sums(g.x, g.v, g.w, g.frozen, p.row_start, p.nbr, p.hist, sim.space.Lbox,
                      sim.space.inv_L, sim.params, dz, nbins, sums)  # fmt: skip

    def read_sums(self, sums: np.ndarray) -> np.ndarray:
        return sums

    def slab_contacts(self, zlo: float, zhi: float, r2: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        g, p, sp = self.sim.grains, self.sim.pairs, self.sim.space
        return cpu.slab_contacts(g.x, g.tag, p.row_start, p.nbr, sp.Lbox, sp.inv_L, zlo, zhi,
                                 r2)  # fmt: skip
