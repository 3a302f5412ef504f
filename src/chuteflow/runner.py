"""The main job: set up a chute, tilt it, run it with checkpoints, series and snapshots.

Output directory layout::

    config.toml        the resolved configuration (every key)
    setup.json         facts about the base, filling and settling
    thermo.csv         kinetic-energy series (units in thermo_units.json)
    profiles.csv       z-binned profiles, stress and the contacts' fabric, one block per window
                       (profile_units.json)
    contact_lifetimes.csv  durations of contacts in the slab over the last lifetime_time tau,
                       with heights and normals when first and last seen
    contact_lifetimes_bed.csv  the same anywhere in the bed (lifetimes by height)
    contact_clusters.csv   clusters of long-lived contacts over the same span
    probes/contact_lifetimes[_bed].<k>.csv  the same two over lifetime_time from every
                       lifetime_probe_every of the flow (probe k), for the errors
    settled.npz        state after settling, before tilting
    checkpoint.npz     last good state (atomic; --resume continues from it)
    segments.csv       each stretch of the flow one process ran: how it began, the device,
                       threads, processor and software, its steps, wall time, grain-steps/s,
                       list rebuilds
    dumps/dump.<step>.lammpstrj   snapshots (LAMMPS text dump; OVITO, ParaView)
    final.npz, final.lammpstrj    the state at the end
    halt.json          run.until = "steady": the regime, why and when it stopped, the window
    blowup.txt         the diagnosis, if the run blew up

The loop is a list of operations with triggers (:mod:`.operations`).
"""

from __future__ import annotations

import functools
import json
import math
import shutil
import sys
from pathlib import Path
from typing import Any

import numba
import numpy as np

from .config import Config, ConfigError, from_dict
from .constants import LIFETIME_RANGE
from .engine import BlowUpError, Simulation
from .files import atomic_write_text, write_csv
from .io import THERMO_UNITS, ThermoWriter, thermo_row, write_dump
from .measure import (
    PROFILE_UNITS,
    ContactClusters,
    ContactLifetimes,
    ProfileSampler,
)
from .operations import (
    Checkpoint,
    Dump,
    LifetimeProbes,
    LifetimeSampling,
    Operation,
    ProfileSampling,
    Progress,
    Run,
    SegmentLog,
    Thermo,
    UntilRegime,
)
from .setup import build_chute, tilt


def run_job(cfg: Config, outdir: str | Path, resume: bool = False, progress: bool = True,
            stop_after: int | None = None, analyze: bool = True,
            overwrite: bool = False) -> Path:  # fmt: skip
    """Run ``cfg`` into ``outdir``. ``stop_after`` (flow steps) interrupts on purpose (tests).

    A blow-up (:class:`BlowUpError`) writes ``blowup.txt`` with the diagnosis and leaves the last
    good checkpoint in place.
    """
    out = Path(outdir)
    if not resume and not overwrite and (out / "config.toml").exists():
        raise ConfigError(
            f"{out} already holds a run: continue it with --resume, or start again with "
            "--overwrite"
        )
    if cfg.run.replicate != (1, 1) and cfg.run.start_from is None:
        raise ConfigError(f"run.replicate = {list(cfg.run.replicate)} tiles a parent's final "
                          "state: it needs run.start_from")  # fmt: skip
    if cfg.run.start_from is not None and not resume:
        d, parent = _parent(cfg)  # refused before any work
        # The child's law comes from its own configuration, not the parent's: say what differs.
        changed = physics_changes(parent, cfg)
        print(f"chuteflow: continuing {d} with " + (", ".join(
            f"{k} = {new!r} (there {old!r})" for k, (old, new) in changed.items())
            or "its contact law, slope and time step"), file=sys.stderr)  # fmt: skip
    if cfg.engine.device == "cuda":
        from .engine.cuda import NO_GPU, available

        if not available():  # refused before the run directory is written
            raise ConfigError(f"engine.device = 'cuda': {NO_GPU}")
    try:
        return _run_job(cfg, out, resume, progress, stop_after, analyze)
    except BlowUpError as err:
        ck = out / "checkpoint.npz"
        last = f"last good checkpoint: {ck}" if ck.exists() else "no checkpoint was written yet"
        atomic_write_text(out / "blowup.txt", f"{err}\n{last}\n")
        raise


def _run_job(cfg: Config, out: Path, resume: bool, progress: bool,
             stop_after: int | None, analyze: bool) -> Path:  # fmt: skip
    if cfg.engine.threads:
        numba.set_num_threads(min(cfg.engine.threads, numba.config.NUMBA_NUM_THREADS))
    ck = out / "checkpoint.npz"
    if resume:
        run = _resume(cfg, out, ck, progress)
    else:
        run = _start(cfg, out, ck, progress)
    run.advance(stop_after)
    run.save(out / "final.npz")
    write_dump(run.sim, out / "final.lammpstrj")
    if run.halt is not None:
        atomic_write_text(out / "halt.json", json.dumps(run.halt, indent=1))
    lt = next(op for op in run.operations if isinstance(op, LifetimeSampling))
    _write_lifetimes(out / "contact_lifetimes.csv", lt.lifetimes)
    if lt.bed is not None:
        _write_lifetimes(out / "contact_lifetimes_bed.csv", lt.bed)
    if lt.clusters is not None:
        lt.clusters.write(out / "contact_clusters.csv")
    sampler = next(op for op in run.operations if isinstance(op, ProfileSampling)).sampler
    if analyze and sampler.n_windows >= 1:
        try:  # the import too: a long run must not be lost to a module changed under it
            from .analyze import analyze_run

            analyze_run(out)
        except Exception as err:  # the run's data stand; say why the analysis did not
            atomic_write_text(out / "analysis_error.txt", f"{type(err).__name__}: {err}\n")
            print(f"chuteflow: analysis failed ({err}); see analysis_error.txt", file=sys.stderr)
    return out


def _operations(cfg: Config, out: Path, ck: Path, sampler: ProfileSampler,
                lifetimes: ContactLifetimes, thermo: ThermoWriter, n: int,
                progress: bool, how: str) -> list[Operation]:  # fmt: skip
    """The operations of a run, in the order they act at a step (:mod:`.operations`); ``how``
    the segment began (start, start_from, resume, extend)."""
    o, r = cfg.output, cfg.run
    total = r.flow_steps
    # The bed's contacts every 5th lifetime sample: touching ones clustered once per tau, and
    # those within the lifetimes' range (the slab's, Fig. 8) for the lifetimes by height.
    # Touching alone would not do for lifetimes: cohesive neighbours resting in the well
    # touch and part every few samples (the quick job: median 0.02 tau against 1.05).
    stride = 5
    interval = o.lifetime_every * stride * r.dt
    clusters = ContactClusters(interval, o.cluster_age, max(int(round(1.0 / interval)), 1),
                               o.cluster_range)  # fmt: skip
    def bed() -> ContactLifetimes:  # the bed's contacts, for the window and for each probe
        return ContactLifetimes(-math.inf, math.inf, interval, LIFETIME_RANGE)

    kw = {"clusters": clusters, "cluster_stride": stride, "bed": bed()}
    if r.until == "steady":  # armed by the judge once the flow is steady
        lt = LifetimeSampling(lifetimes, o.lifetime_every, armed=False, **kw)
    else:  # over the last lifetime_time of the flow
        lt_steps = int(round(o.lifetime_time / r.dt))
        after = max(total - lt_steps, 0) if lt_steps else total
        lt = LifetimeSampling(lifetimes, o.lifetime_every, after=after, **kw)
    ops: list[Operation] = [ProfileSampling(sampler, o.sample_every), lt]
    if o.lifetime_probe_every > 0 and o.lifetime_time > 0:  # the same on earlier stretches
        sampling = LifetimeSampling(
            ContactLifetimes(lifetimes.zlo, lifetimes.zhi, lifetimes.interval),
            o.lifetime_every, armed=False, cluster_stride=stride,
            bed=bed(), prefix="probe_")  # fmt: skip
        ops.append(LifetimeProbes(sampling, int(round(o.lifetime_probe_every / r.dt)),
                                  int(round(o.lifetime_time / r.dt)),
                                  functools.partial(_write_probe, out)))  # fmt: skip
    ops.append(Thermo(thermo, o.thermo_every))
    if r.until == "steady":
        ops.append(UntilRegime(o.thermo_every, r.average_time, r.steady_tol, r.stop_runaway,
                               lt, o.lifetime_time, r.dt, r.steady_rule,
                               r.steady_windows))  # fmt: skip
    ops.append(Checkpoint(ck, o.checkpoint_every))
    ops.append(SegmentLog(out / "segments.csv", o.checkpoint_every, how))
    if o.dump_every:
        ops.append(Dump(out / "dumps", o.dump_every))
    ops.append(Progress(o.thermo_every, total, n, progress))
    return ops


def physics_changes(parent: Config, cfg: Config) -> dict[str, tuple[Any, Any]]:
    """The settings of the physics, the contact law (``contact.*``), the slope ``run.theta``
    and the time step ``run.dt``, in which a continuation ``cfg`` differs from its ``parent``:
    key -> (the parent's value, this run's)."""
    old = {f"contact.{k}": v for k, v in parent.contact.model_dump().items()}
    new = {f"contact.{k}": v for k, v in cfg.contact.model_dump().items()}
    old.update({"run.theta": parent.run.theta, "run.dt": parent.run.dt})
    new.update({"run.theta": cfg.run.theta, "run.dt": cfg.run.dt})
    return {k: (old[k], new[k]) for k in new if old.get(k) != new[k]}


def _parent(cfg: Config) -> tuple[Path, Config]:
    """The run that ``run.start_from`` names, checked: finished, and of the same geometry."""
    d = Path(str(cfg.run.start_from))
    where = f"run.start_from = {str(d)!r}"
    if not (d / "final.npz").exists() or not (d / "config.toml").exists():
        raise ConfigError(f"{where}: no finished run there (final.npz and config.toml needed)")
    parent = from_dict(_toml_load(d / "config.toml"))
    why = parent.geometry.continuation_mismatch(cfg.geometry, *cfg.run.replicate)
    if why:
        raise ConfigError(f"{where}: {why}")
    return d, parent


def _start(cfg: Config, out: Path, ck: Path, progress: bool) -> Run:
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "config.toml", cfg.to_toml())
    atomic_write_text(out / "thermo_units.json", json.dumps(THERMO_UNITS, indent=1))
    atomic_write_text(out / "profile_units.json", json.dumps(PROFILE_UNITS, indent=1))
    # Nothing of an earlier run may survive (--overwrite): its files would mix with ours.
    stale = ("profiles.csv", "contact_lifetimes.csv", "final.npz", "final.lammpstrj",
             "blowup.txt", "analysis_error.txt", "checkpoint.npz", "settled.npz", "halt.json",
             "contact_clusters.csv", "contact_lifetimes_bed.csv", "contact_fabric.csv",
             "segments.csv")
    for name in stale:
        (out / name).unlink(missing_ok=True)
    for sub in ("dumps", "analysis", "probes"):
        if (out / sub).is_dir():
            shutil.rmtree(out / sub)
    thermo = ThermoWriter(out / "thermo.csv")
    o = cfg.output
    if cfg.run.start_from is not None:
        sim, info, zmax, slab = _continue_from(cfg)
    else:
        sim, info = _pour(cfg, thermo, progress)
        top = float(sim.positions[:, 2].max())
        # Bins reach 10 d above the settled bed: flows dilate; saltating grains are left out.
        zmax = top + 10.0
        bed = top - info["base_top"]
        slab = (info["base_top"] + 0.2 * bed, info["base_top"] + 0.4 * bed)
        sim.save(out / "settled.npz")
    atomic_write_text(out / "setup.json", json.dumps(info, indent=1))
    tilt(sim, cfg.run.theta)
    zlo = o.lifetime_zlo if o.lifetime_zlo is not None else slab[0]
    zhi = o.lifetime_zhi if o.lifetime_zhi is not None else slab[1]
    sampler = ProfileSampler(zmax, o.profile_dz, o.profile_window, out / "profiles.csv")
    lifetimes = ContactLifetimes(zlo, zhi, o.lifetime_every * cfg.run.dt)
    run = Run(sim, sim.step, cfg.run.flow_steps,
              _operations(cfg, out, ck, sampler, lifetimes, thermo, sim.n, progress,
                          "start" if cfg.run.start_from is None else "start_from"))
    run.save(ck)
    if o.dump_every:
        write_dump(sim, out / "dumps" / f"dump.{sim.step}.lammpstrj")
    return run


def _pour(cfg: Config, thermo: ThermoWriter, progress: bool) -> tuple[Simulation, dict]:
    """Base, filling and settling (SPEC §5.1-2), the settling series in thermo.csv."""
    from tqdm import tqdm

    bar = tqdm(total=int(cfg.run.settle_max_time / cfg.run.dt), desc="settle", unit="step",
               unit_scale=True, disable=not progress, dynamic_ncols=True)  # fmt: skip

    def on_settle(s: Simulation, ke: float) -> None:
        thermo.write(thermo_row(s, "settle"))
        bar.update(s.step - bar.n)
        bar.set_postfix_str(f"t={s.time:.2f} tau KE/grain={ke:.3g}", refresh=False)

    try:
        sim, info = build_chute(cfg, progress=on_settle)
    finally:
        bar.close()
    if info["settle_ke_per_grain"] >= cfg.run.settle_ke:
        print(f"chuteflow: the bed did not settle within run.settle_max_time = "
              f"{cfg.run.settle_max_time:g} tau (KE per grain {info['settle_ke_per_grain']:.3g} "
              f"m g d, run.settle_ke = {cfg.run.settle_ke:g}); it is tilted as it is",
              file=sys.stderr)  # fmt: skip
    return sim, info


def _continue_from(cfg: Config) -> tuple[Simulation, dict, float, tuple[float, float]]:
    """The parent's final state with this run's contact law, time step and engine
    (``run.start_from``): the grains, their velocities and contact histories as they were."""
    d, parent = _parent(cfg)
    sim, extra = Simulation.load(d / "final.npz", cfg.engine)
    nx, ny = cfg.run.replicate
    if (nx, ny) != (1, 1):
        sim = sim.replicate(nx, ny, cfg.run.replicate_kick, cfg.run.seed)
    if parent.contact != cfg.contact or parent.run.dt != cfg.run.dt:
        sim.set_contact(cfg.contact, cfg.run.dt)
    info = json.loads((d / "setup.json").read_text())
    info.update(start_from=str(d.resolve()), start_time=sim.time,
                changed_from_parent={k: list(v) for k, v in physics_changes(parent, cfg).items()},
                start_from_flow_time=(sim.step - int(extra["flow_start"])) * parent.run.dt)
    if (nx, ny) != (1, 1):
        info.update(replicate=[nx, ny], n_base=float(sim.frozen.sum()),
                    n_flowing=float(sim.n - sim.frozen.sum()))
    zmax = float(extra["prof_nbins"] * extra["prof_dz"])
    return sim, info, zmax, (float(extra["lt_zlo"]), float(extra["lt_zhi"]))


def _resume(cfg: Config, out: Path, ck: Path, progress: bool) -> Run:
    if not ck.exists():
        raise ConfigError(f"--resume: no checkpoint in {out}")
    extending = False
    saved = from_dict(_toml_load(out / "config.toml"))
    if not _same(saved, cfg):
        if not _same(saved, cfg, extend=True):
            raise ConfigError(
                f"--resume: the configuration differs from the one in {out / 'config.toml'}"
                " (only engine.threads, engine.device and a larger run.steps, run.max_time or "
                "run.steady_windows may change)"
            )
        extending = True  # a longer run: carry on to the new end
        atomic_write_text(out / "config.toml", cfg.to_toml())
    # Bit-identical continuation holds on the same device; another device continues the
    # same physics with its own rounding.
    sim, extra = Simulation.load(ck, threads=cfg.engine.threads, device=cfg.engine.device)
    o = cfg.output
    thermo = ThermoWriter(out / "thermo.csv", resume_step=sim.step)
    sampler = ProfileSampler(float(extra["prof_nbins"] * extra["prof_dz"]), o.profile_dz,
                             o.profile_window, out / "profiles.csv")  # fmt: skip
    lifetimes = ContactLifetimes(float(extra["lt_zlo"]), float(extra["lt_zhi"]),
                                 float(extra["lt_interval"]))  # fmt: skip
    run = Run(sim, int(extra["flow_start"]), cfg.run.flow_steps,
              _operations(cfg, out, ck, sampler, lifetimes, thermo, sim.n, progress,
                          "extend" if extending else "resume"))
    run.restore(extra)
    if extending:
        lt = next(op for op in run.operations if isinstance(op, LifetimeSampling))
        judge = next((op for op in run.operations if isinstance(op, UntilRegime)), None)
        # More windows after a steady verdict: it stands, the flow runs on to the new last
        # window, and the lifetimes are sampled afresh after that.
        more = (judge is not None and not math.isnan(judge.t_reached)
                and cfg.run.steady_windows > saved.run.steady_windows)  # fmt: skip
        if run.halt is not None and (run.halt.get("max_time_reached")
                                     or (more and run.halt.get("regime") == "steady")):
            run.halt = None  # a longer max_time or more windows: the judge carries on
        if more and run.halt is None:
            lt.arm(False)
        if run.halt is None:  # carrying on: an earlier verdict no longer stands
            (out / "halt.json").unlink(missing_ok=True)
        if cfg.run.until == "steps" and run.done <= lt.trigger.after:
            # The lifetimes belong to the last lifetime_time of the flow: sample them afresh
            # before the new end.
            lt.arm(True)
    return run


def same_config(run_dir: str | Path, cfg: Config, extend: bool = False) -> bool:
    """Whether ``run_dir/config.toml`` is ``cfg`` up to the settings a resume may change
    (engine threads and device; with ``extend``, also a run.steps, run.max_time and
    run.steady_windows at least the saved ones)."""
    return _same(from_dict(_toml_load(Path(run_dir) / "config.toml")), cfg, extend)


#: The run settings that a resume may raise: a longer run of the same trajectory.
_EXTENDABLE = ("steps", "max_time", "steady_windows")


def _same(saved: Config, cfg: Config, extend: bool = False) -> bool:
    free: dict[str, Any] = {"engine": {"threads", "device"}}
    if extend:
        if any(getattr(cfg.run, k) < getattr(saved.run, k) for k in _EXTENDABLE):
            return False
        free["run"] = set(_EXTENDABLE)
    free["preset"] = True  # a label: the values it stood for are compared
    return saved.model_dump(exclude=free) == cfg.model_dump(exclude=free)


def _write_lifetimes(path: Path, lt: ContactLifetimes) -> None:
    closed, still = lt.closed_durations, lt.open_durations
    where = (f"with midpoint in {lt.zlo:.3f} <= z <= {lt.zhi:.3f} d" if math.isfinite(lt.zhi)
             else "anywhere in the bed")  # fmt: skip
    write_csv(path, {"duration": np.concatenate([closed, still]),
                     "still_open": np.repeat([0, 1], [closed.size, still.size]),
                     "start": np.concatenate([lt.closed_starts, lt.open_starts]),
                     "z": np.concatenate([lt.closed_heights, lt.open_heights]),
                     **_normals(np.concatenate([lt.closed_births, lt.open_births]), "0"),
                     **_normals(np.concatenate([lt.closed_deaths, lt.open_deaths]), "1"),
                     "pair": np.concatenate([lt.closed_pairs, lt.open_pairs])},
                comment=f"contacts (centres within {math.sqrt(lt.r2):.6g} d) {where}; sampled "
                f"every {lt.interval:g} tau over {lt.samples} samples; z: the midpoint's height "
                "when first seen [d from the bottom of the base]; nx0 ny0 nz0, nx1 ny1 nz1: the "
                "unit normal from the lower grain's centre to the upper's when first and last "
                "seen; pair: tag_lo * N + tag_hi (N grains; -1: unknown)")  # fmt: skip


def _write_probe(out: Path, k: int, sampling: LifetimeSampling) -> None:
    """Probe k's contacts (:class:`LifetimeProbes`): the slab's and the bed's, as the run's."""
    _write_lifetimes(out / "probes" / f"contact_lifetimes.{k}.csv", sampling.lifetimes)
    assert sampling.bed is not None
    _write_lifetimes(out / "probes" / f"contact_lifetimes_bed.{k}.csv", sampling.bed)


def _normals(n: np.ndarray, when: str) -> dict[str, np.ndarray]:
    return {f"n{c}{when}": n[:, k] for k, c in enumerate("xyz")}


def _toml_load(path: Path) -> dict:
    from .config import tomllib

    return tomllib.loads(path.read_text())
