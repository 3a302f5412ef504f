"""The run loop as operations with triggers (HOOMD-blue's ``sim.operations``).

A :class:`Run` holds the simulation and a list of :class:`Operation` s. Each operation has a
:class:`Trigger` (every so many flow steps, from some step on) and acts on the run when it fires;
it keeps its own state, which travels in the checkpoint under its own keys. The loop advances the
simulation straight to the next step at which any operation fires, so intervals need not be
multiples of each other. An operation may stop the run (``run.stop``): the until-steady judge
does, like LAMMPS's ``fix halt``.

The operations of a ``chuteflow run``, in the order they act at a step: profile sampling,
contact-lifetime sampling, the thermo row (with the blow-up check), the until-steady judge,
the checkpoint, the segment log, the snapshot, the progress bar.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import platform
import subprocess
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .analysis import Regime, judge_until
from .constants import VERSION
from .engine import Simulation
from .files import write_csv
from .io import ThermoWriter, read_segments, thermo_row, write_dump
from .measure import ContactClusters, ContactLifetimes, ProfileSampler


@dataclass(frozen=True)
class Trigger:
    """Fires at the flow steps that are multiples of ``period`` and above ``after``; also at the
    run's last step where ``at_end``. A period of 0 never fires on its own."""

    period: int
    after: int = 0
    at_end: bool = False

    def next_step(self, done: int) -> int | None:
        """The first step above ``done`` at which it fires (None: never on its own)."""
        if self.period <= 0:
            return None
        first = max(done, self.after) + 1
        return -(-first // self.period) * self.period

    def fires(self, done: int, last: bool) -> bool:
        on_period = self.period > 0 and done > self.after and done % self.period == 0
        return on_period or (self.at_end and last)


class Operation:
    """One thing the run loop does when its trigger fires. ``state``/``restore`` carry what it
    must remember across a checkpoint (keys prefixed with its own name)."""

    trigger: Trigger = Trigger(0)

    def next_step(self, done: int) -> int | None:
        """The next flow step at which this operation needs the loop to stop (its trigger's)."""
        return self.trigger.next_step(done)

    def act(self, run: Run) -> None:
        raise NotImplementedError

    def state(self) -> dict[str, np.ndarray]:
        return {}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        return None

    def open(self, run: Run) -> None:
        """At the start of the loop, before its first step."""
        return None

    def close(self, run: Run) -> None:
        """At the end of the loop, finished or not."""
        return None


class Run:
    """A simulation after its tilt and the operations that act on it.

    ``flow_start`` is the step of the tilt; ``end`` the most flow steps; ``done`` the flow steps
    run so far. An operation ends the run early by calling :meth:`stop` with what it found."""

    def __init__(self, sim: Simulation, flow_start: int, end: int,
                 operations: Iterable[Operation] = ()) -> None:  # fmt: skip
        self.sim = sim
        self.flow_start = int(flow_start)
        self.end = int(end)
        self.operations: list[Operation] = list(operations)
        self.halt: dict[str, Any] | None = None
        self.last_row: dict[str, object] | None = None

    @property
    def done(self) -> int:
        return self.sim.step - self.flow_start

    @property
    def flow_time(self) -> float:
        """Time since the tilt [tau]."""
        return self.done * self.sim.dt

    @property
    def finished(self) -> bool:
        return self.halt is not None or self.done >= self.end

    def stop(self, **halt: Any) -> None:
        self.halt = halt

    def state(self) -> dict[str, Any]:
        out: dict[str, Any] = {"flow_start": self.flow_start,
                               "halt_json": np.array(json.dumps(self.halt))}  # fmt: skip
        for op in self.operations:
            out.update(op.state())
        return out

    def save(self, path: str | Path) -> None:
        self.sim.save(path, **self.state())

    def restore(self, extra: dict[str, np.ndarray]) -> None:
        self.halt = json.loads(str(extra["halt_json"])) if "halt_json" in extra else None
        for op in self.operations:
            op.restore(extra)

    def advance(self, stop_after: int | None = None) -> None:
        """Run until the end or a stop; ``stop_after`` flow steps interrupts on purpose (tests)."""
        for op in self.operations:
            op.open(self)
        try:
            while not self.finished:
                if stop_after is not None and self.done >= stop_after:
                    raise KeyboardInterrupt
                nxt = [s for op in self.operations
                       if (s := op.next_step(self.done)) is not None]  # fmt: skip
                target = min([self.end, *nxt])
                self.sim.run(target - self.done)
                for op in self.operations:
                    if op.trigger.fires(self.done, self.finished):
                        op.act(self)
        finally:
            for op in self.operations:
                op.close(self)


# --- the operations of a chuteflow run ---------------------------------------------------------


class ProfileSampling(Operation):
    """Adds a sample to the z-binned profiles and stress (:class:`ProfileSampler`)."""

    def __init__(self, sampler: ProfileSampler, every: int) -> None:
        self.sampler, self.trigger = sampler, Trigger(every)

    def act(self, run: Run) -> None:
        self.sampler.sample(run.sim)

    def state(self) -> dict[str, np.ndarray]:
        return self.sampler.state()

    def restore(self, state: dict[str, np.ndarray]) -> None:
        self.sampler.restore(state)


class LifetimeSampling(Operation):
    """Samples the contacts of the lifetime slab (:class:`ContactLifetimes`) while ``armed``:
    from ``after`` on (the last lifetime_time of a run of fixed length), or from when the
    until-steady judge arms it; and, every ``cluster_stride``-th time, the bed's contacts for
    the clusters of long-lived contacts (:class:`ContactClusters`) and for the lifetimes by
    height (``bed``: a :class:`ContactLifetimes` over the whole bed); a checkpoint written
    before the bed's trackers were kept starts them afresh (one's fabric, now in the profiles,
    is dropped)."""

    def __init__(self, lifetimes: ContactLifetimes, every: int, after: int = 0,
                 armed: bool = True, clusters: ContactClusters | None = None,
                 cluster_stride: int = 5, bed: ContactLifetimes | None = None,
                 prefix: str = "") -> None:  # fmt: skip
        self.lifetimes, self.trigger = lifetimes, Trigger(every, after=after)
        self.prefix = prefix  # before its checkpoint keys (a second one's apart)
        self.clusters, self.cluster_stride, self.bed = clusters, cluster_stride, bed
        self.armed = armed
        self.since = math.nan  # flow time [tau] of the first sample since armed

    def next_step(self, done: int) -> int | None:
        # Unarmed, it asks for no stops: the loop runs on in the others' longer chunks.
        return self.trigger.next_step(done) if self.armed else None

    def act(self, run: Run) -> None:
        if self.armed:
            if self.lifetimes.samples == 0:
                self.since = run.flow_time
            scan = None
            if self.lifetimes.samples % self.cluster_stride == 0:
                bed = [t for t in (self.clusters, self.bed) if t is not None]
                if bed:  # one pass over the list for all, at the widest range
                    r2 = max(t.r2 for t in (*bed, self.lifetimes))
                    scan = run.sim.backend.slab_contacts(-math.inf, math.inf, r2)
                    for tracker in bed:
                        tracker.sample(run.sim, scan)
            self.lifetimes.sample(run.sim, scan)

    def arm(self, on: bool) -> None:
        """Start (or stop) sampling afresh."""
        self.armed = on
        self.since = math.nan
        for tracker in (self.lifetimes, self.clusters, self.bed):
            if tracker is not None:
                tracker.reset()

    def sampled_time(self, run: Run) -> float:
        return run.flow_time - self.since if self.lifetimes.samples else 0.0

    def state(self) -> dict[str, np.ndarray]:
        p = self.prefix
        return {**self.lifetimes.state(p + "lt_"), p + "lt_armed": np.array(self.armed),
                p + "lt_since": np.array(self.since),
                **(self.clusters.state() if self.clusters is not None else {}),
                **(self.bed.state(p + "bed_") if self.bed is not None else {})}  # fmt: skip

    def restore(self, state: dict[str, np.ndarray]) -> None:
        p = self.prefix
        self.lifetimes.restore(state, p + "lt_")
        self.armed = bool(state[p + "lt_armed"])
        self.since = float(state[p + "lt_since"])
        if self.clusters is not None:
            self.clusters.restore(state)
        if self.bed is not None:
            if p + "bed_keys" in state:
                self.bed.restore(state, p + "bed_")
            else:
                self.bed.reset()


class LifetimeProbes(Operation):
    """The contact lifetimes sampled on earlier stretches of the flow too: over
    ``length`` flow steps from every ``period``-th (from the first period on), a
    :class:`LifetimeSampling` of its own (``sampling``: the slab's and the bed's trackers, as
    the run's) follows the contacts; at a probe's end ``write(k, sampling)`` keeps its
    contacts (probe k = 1, 2, ...) and the trackers start afresh. A probe the run ends in is
    not kept; one a resumed run rewrites is the same (a resumed run is the run). The
    analysis measures the contact numbers on each probe of the levelled flow
    (``analyze.probe_scatter``), as the window's scatter does the profile's."""

    def __init__(self, sampling: LifetimeSampling, period: int, length: int,
                 write: Any) -> None:  # fmt: skip
        if not 0 < length < period:
            raise ValueError(f"LifetimeProbes: need 0 < length < period, got {length}, {period}")
        self.sampling, self.period, self.length, self.write = sampling, period, length, write
        self.trigger = Trigger(sampling.trigger.period)  # acts at the sampling's steps
        self.probe = 0  # the probe being sampled (0: none)

    def _span(self, done: int) -> tuple[int, int]:
        # The probe whose steps (k P, k P + L] hold ``done`` or come next after it.
        k = max(done // self.period, 1)
        if done >= k * self.period + self.length:
            k += 1
        return k, k * self.period

    def next_step(self, done: int) -> int | None:
        _, start = self._span(done)
        every = self.trigger.period
        first = max(done, start) + 1
        return -(-first // every) * every

    def act(self, run: Run) -> None:
        done = run.done
        k, start = self._span(done - 1)  # the probe a step in (k P, k P + L] belongs to
        if not start < done <= start + self.length:
            return
        if self.probe != k:
            if done > start + self.trigger.period:  # begun before a checkpoint without it
                return
            self.sampling.arm(True)
            self.probe = k
        self.sampling.act(run)
        if done + self.trigger.period > start + self.length:  # its last sample
            self.write(k, self.sampling)
            self.sampling.arm(False)
            self.probe = 0

    def state(self) -> dict[str, np.ndarray]:
        return {**self.sampling.state(), "probe_at": np.int64(self.probe)}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        if "probe_at" not in state:  # a checkpoint from before probes: start afresh
            self.sampling.arm(False)
            self.probe = 0
            return
        self.sampling.restore(state)
        self.probe = int(state["probe_at"])


class Thermo(Operation):
    """Checks the state for a blow-up, then writes a row of the kinetic-energy series."""

    def __init__(self, writer: ThermoWriter, every: int) -> None:
        self.writer, self.trigger = writer, Trigger(every, at_end=True)

    def act(self, run: Run) -> None:
        run.sim.check()
        run.last_row = thermo_row(run.sim, "flow")
        self.writer.write(run.last_row)

    def close(self, run: Run) -> None:
        self.writer.close()


class UntilRegime(Operation):
    """``run.until = "steady"``: after each thermo row, judges the flow so far
    (:func:`analysis.judge_until` with run.steady_rule) and stops the run once its regime is
    known. Once the judge says steady (at ``t_reached``, over the last average_time), the flow
    runs on for ``windows - 1`` more average_time windows, then the contact lifetimes are
    sampled for lifetime_time more and the run stops: its averaging window is the last
    average_time (with one window, the span judged steady) and the lifetime_time after it; the
    windows before it are there for the errors (:class:`analysis.WindowScatter`). At max_time
    the last average_time is judged with :meth:`Regime.at_end`, the lifetimes having been
    sampled over the last lifetime_time."""

    def __init__(self, every: int, average_time: float, tol: float, stop_runaway: bool,
                 lifetimes: LifetimeSampling, lifetime_time: float, dt: float,
                 rule: str = "trend", windows: int = 1) -> None:  # fmt: skip
        self.trigger = Trigger(every, at_end=True)
        self.rule, self.windows = rule, windows
        self.average_time, self.tol, self.stop_runaway = average_time, tol, stop_runaway
        self.lifetimes, self.lifetime_time = lifetimes, lifetime_time
        self.lifetime_steps = int(round(lifetime_time / dt))
        self.series: list[tuple[float, float, float]] = []  # (flow time, KE/grain, mean v_x)
        self.t_reached = math.nan
        self.reason = ""

    def act(self, run: Run) -> None:
        row = run.last_row
        assert row is not None, "UntilRegime acts after Thermo"
        now = run.flow_time
        self.series.append((now, float(row["ke_per_grain"]), float(row["vx_mean"])))
        t, ke, vx = np.array(self.series).T
        at_end = run.done >= run.end
        if math.isnan(self.t_reached):
            verdict = judge_until(t, ke, vx, self.average_time, self.tol, self.stop_runaway,
                                  self.rule)  # fmt: skip
            if verdict.regime == "steady":
                self.t_reached, self.reason = now, verdict.reason
            elif verdict.regime is not None:
                self._stop(run, verdict.regime, verdict.reason, now - self.average_time,
                           verdict.regime_obj)  # fmt: skip
                return
            elif at_end:
                reg = Regime.at_end(t, ke, (now - self.average_time, now), self.tol)
                self._stop(run, reg.regime, f"max_time reached: by the end-of-run rule "
                           f"(analysis.END_RULE) {reg.reason()} (the last "
                           f"{self.average_time:g} tau)", now - self.average_time, reg,
                           max_time=True, settled=reg.settled)  # fmt: skip
                return
            elif run.done >= run.end - self.lifetime_steps and not self.lifetimes.armed:
                self.lifetimes.arm(True)  # the last lifetime_time before max_time
        if math.isnan(self.t_reached):
            return
        last = self.t_reached + (self.windows - 1) * self.average_time  # the averaged window's end
        if not self.lifetimes.armed and (now >= last - 1e-9
                                         or run.done >= run.end - self.lifetime_steps):
            self.lifetimes.arm(True)
        if self.lifetimes.armed and (
                at_end or self.lifetimes.sampled_time(run) >= self.lifetime_time - 1e-9):
            t0 = (self.t_reached if self.windows == 1
                  else min(last, now - self.lifetime_time)) - self.average_time  # fmt: skip
            reg = self._trend_since(t, ke, t0)
            self._stop(run, "steady", self.reason, t0, reg, max_time=at_end, settled=True)

    def _trend_since(self, t: np.ndarray, ke: np.ndarray, t_from: float) -> Regime:
        """The regime rule on the series from ``t_from`` [tau of flow] on."""
        sel = t >= t_from - 1e-9
        return Regime.compute(t[sel], ke[sel], window_frac=1.0, tol=self.tol)

    def _stop(self, run: Run, regime: str, reason: str, t_from: float, reg: Regime | None,
              max_time: bool = False, settled: bool = False) -> None:  # fmt: skip
        """Stop with the window (t_from, now] of the flow clock; the KE change and error are
        those of the whole window."""
        # Times on the clock of thermo.csv (the simulation's), as the analysis reads them.
        t_tilt = run.flow_start * run.sim.dt
        run.stop(
            until="steady", regime=regime, reason=reason, max_time_reached=max_time,
            flow_time=run.flow_time,
            t_reached=None if math.isnan(self.t_reached) else t_tilt + self.t_reached,
            window=[t_tilt + max(t_from, 0.0), t_tilt + run.flow_time],
            relative_ke_change=None if reg is None else reg.relative_change,
            relative_ke_change_err=None if reg is None else reg.relative_change_err,
            settled=settled, basis=None if reg is None else reg.basis,
            lifetimes_from=(t_tilt + self.lifetimes.since
                            if self.lifetimes.lifetimes.samples else None),
        )  # fmt: skip

    def state(self) -> dict[str, np.ndarray]:
        return {"until_series": np.array(self.series, dtype=np.float64).reshape(-1, 3),
                "until_t_reached": np.array(self.t_reached),
                "until_reason": np.array(self.reason)}  # fmt: skip

    def restore(self, state: dict[str, np.ndarray]) -> None:
        self.series = [tuple(r) for r in state["until_series"].tolist()]
        self.t_reached = float(state["until_t_reached"])
        self.reason = str(state["until_reason"])


class Checkpoint(Operation):
    """Writes the state and every operation's state atomically (``--resume`` reads it)."""

    def __init__(self, path: Path, every: int) -> None:
        self.path, self.trigger = path, Trigger(every, at_end=True)

    def act(self, run: Run) -> None:
        run.save(self.path)


class SegmentLog(Operation):
    """``segments.csv``: a row for each stretch of the flow loop one process ran (a run from its
    tilt, a ``--resume``, an extension), saying how it began, where it ran (device, threads, the
    CPU's or GPU's name, host, software) and what it did (flow steps and time, wall time,
    grain-steps/s over all grains, neighbour-list rebuilds under which ``engine.skin_frame``).
    The row is rewritten after every checkpoint and at the end, so the row of a segment that was
    killed ends at the checkpoint its resume starts from.
    ``config.toml`` names the engine a run was started with; this says what each part ran on."""

    NAMES = ("segment", "how", "started_utc", "step_from", "step_to", "flow_time_from",
             "flow_time_to", "wall_s", "grain_steps_per_s", "rebuilds", "skin_frame",
             "n_grains", "device", "threads", "processor", "host", "chuteflow", "numba", "numpy",
             "python")  # fmt: skip

    def __init__(self, path: Path, every: int, how: str) -> None:
        self.path, self.how, self.trigger = path, how, Trigger(every, at_end=True)
        self.rows: list[dict[str, Any]] = []
        self.row: dict[str, Any] | None = None
        self.t0 = 0.0
        self.rebuilds0 = 0

    def open(self, run: Run) -> None:
        # Rows past this segment's first step belong to a stretch the checkpoint left out.
        self.rows = [r for r in read_segments(self.path)
                     if int(r.get("step_to") or 0) <= run.sim.step]  # fmt: skip
        device = run.sim.engine.device
        self.row = {"segment": len(self.rows), "how": self.how,
                    "started_utc": datetime.datetime.now(datetime.timezone.utc)
                    .isoformat(timespec="seconds"),
                    "step_from": run.sim.step, "flow_time_from": run.flow_time,
                    "n_grains": run.sim.n, "device": device,
                    "skin_frame": run.sim.engine.skin_frame,
                    "threads": 0 if device == "cuda" else _numba_threads(),
                    "processor": _processor(device), "host": platform.node(),
                    **_software()}  # fmt: skip
        self.t0 = time.perf_counter()
        self.rebuilds0 = run.sim.n_rebuilds
        self.act(run)

    def act(self, run: Run) -> None:
        if self.row is None:
            return
        wall = time.perf_counter() - self.t0
        steps = run.sim.step - int(self.row["step_from"])
        self.row.update(step_to=run.sim.step, flow_time_to=run.flow_time, wall_s=wall,
                        grain_steps_per_s=steps * run.sim.n / wall if steps and wall else None,
                        rebuilds=run.sim.n_rebuilds - self.rebuilds0)
        write_csv(self.path, rows=[*self.rows, self.row], names=self.NAMES,
                  fmt={"flow_time_from": ".10g", "flow_time_to": ".10g", "wall_s": ".1f",
                       "grain_steps_per_s": ".4g"})  # fmt: skip


def _numba_threads() -> int:
    import numba

    return int(numba.get_num_threads())


def _processor(device: str) -> str:
    """The GPU's name on ``cuda``; else the CPU's model name (Linux) or what platform says."""
    if device == "cuda":
        from numba import cuda

        name = getattr(cuda.current_context().device, "name", "numba's CUDA simulator")
        return name.decode() if isinstance(name, bytes) else str(name)
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} cores)"
    except OSError:
        pass
    return f"{platform.processor() or platform.machine()} ({os.cpu_count()} cores)"


def _software() -> dict[str, str]:
    version = VERSION
    here = Path(__file__).resolve().parent
    if here.parent.name != "src" or not (here.parent.parent / "pyproject.toml").exists():
        return _versions(version)  # an installed copy: no checkout to name
    try:  # the commit, where chuteflow runs from a checkout
        rev = subprocess.run(["git", "-C", str(here), "describe", "--always", "--dirty"],
                             capture_output=True, text=True, timeout=10)  # fmt: skip
        if rev.returncode == 0 and rev.stdout.strip():
            version = f"{version}+{rev.stdout.strip()}"
    except (OSError, subprocess.SubprocessError):
        pass
    return _versions(version)


def _versions(chuteflow: str) -> dict[str, str]:
    import numba

    return {"chuteflow": chuteflow, "numba": numba.__version__, "numpy": np.__version__,
            "python": platform.python_version()}


class Dump(Operation):
    """Writes a LAMMPS text snapshot into ``dumps/``."""

    def __init__(self, folder: Path, every: int) -> None:
        self.folder, self.trigger = folder, Trigger(every)

    def act(self, run: Run) -> None:
        write_dump(run.sim, self.folder / f"dump.{run.sim.step}.lammpstrj")


class Progress(Operation):
    """A tqdm bar on stderr: flow steps, simulated time, KE per grain, grain-steps/s, ETA (to
    max_time where the run stops by its regime)."""

    def __init__(self, every: int, total: int, n: int, enabled: bool, label: str = "flow") -> None:
        self.trigger, self.n = Trigger(every, at_end=True), n
        self.total, self.label, self.enabled = total, label, enabled
        self.bar: Any = None

    def act(self, run: Run) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            # Opened at the first report, from where the run stands: a resumed run's earlier
            # steps count neither for its rate nor for its ETA.
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, initial=run.done, desc=self.label, unit="step",
                            unit_scale=True, dynamic_ncols=True, leave=True)  # fmt: skip
        self.bar.update(run.done - self.bar.n)
        rate = self.bar.format_dict.get("rate") or 0.0
        ke = float(run.last_row["ke_per_grain"]) if run.last_row else math.nan  # type: ignore[arg-type]
        self.bar.set_postfix_str(f"t={run.sim.time:.2f} tau KE/grain={ke:.4g} "
                                 f"{rate * self.n / 1e6:.1f} M grain-steps/s", refresh=False)

    def close(self, run: Run) -> None:
        if self.bar is not None:
            self.bar.close()
