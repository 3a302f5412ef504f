"""The main job: set up a chute, tilt it, run it with checkpoints, series and snapshots.

Output directory layout::

    config.toml        the resolved configuration (every key)
    setup.json         facts about the base, filling and settling
    thermo.csv         kinetic-energy series (units in thermo_units.json)
    profiles.csv       z-binned profiles and stress, one block per window (profile_units.json)
    contact_lifetimes.csv  durations of contacts in the slab over the last lifetime_time tau
    settled.npz        state after settling, before tilting
    checkpoint.npz     last good state (atomic; --resume continues from it)
    dumps/dump.<step>.lammpstrj   snapshots (LAMMPS text dump; OVITO, ParaView)
    final.npz, final.lammpstrj    the state at the end
    blowup.txt         the diagnosis, if the run blew up
"""

from __future__ import annotations

import collections
import json
import math
import shutil
import sys
import time
from pathlib import Path

import numba

from .config import Config, ConfigError, from_dict
from .engine import BlowUpError, Simulation
from .io import THERMO_UNITS, ThermoWriter, atomic_write_text, thermo_row, write_dump
from .measure import PROFILE_UNITS, ContactLifetimes, ProfileSampler
from .setup import build_chute, tilt


class _Progress:
    """Progress on stderr: simulated time, kinetic energy, grain-steps/s, ETA (the rate over the
    last 20 updates, so that the ETA follows changes in speed)."""

    def __init__(self, total: int, n: int, label: str, enabled: bool) -> None:
        self.total, self.n, self.label, self.enabled = total, n, label, enabled
        self.marks: collections.deque[tuple[float, int]] = collections.deque(maxlen=20)

    def update(self, done: int, sim: Simulation, ke_per_grain: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        self.marks.append((now, done))
        (t0, d0), (t1, d1) = self.marks[0], self.marks[-1]
        rate = (d1 - d0) / (t1 - t0) if t1 > t0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else math.inf
        eta_s = "?" if not math.isfinite(eta) else time.strftime("%H:%M:%S", time.gmtime(eta))
        frac = done / self.total if self.total else 1.0
        bar = "#" * int(24 * frac) + "-" * (24 - int(24 * frac))
        sys.stderr.write(
            f"\r{self.label} [{bar}] {100 * frac:5.1f}%  t={sim.time:9.3f} tau  "
            f"KE/grain={ke_per_grain:10.4g}  {rate * self.n / 1e6:6.2f} M grain-steps/s  "
            f"ETA {eta_s}   "
        )
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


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
        if not ck.exists():
            raise ConfigError(f"--resume: no checkpoint in {out}")
        extending = False
        if not same_config(out, cfg):
            if not same_config(out, cfg, extend=True):
                raise ConfigError(
                    f"--resume: the configuration differs from the one in {out / 'config.toml'}"
                    " (only engine.threads, engine.device and a larger run.steps may change)"
                )
            extending = True  # a longer run: carry on to the new end
            atomic_write_text(out / "config.toml", cfg.to_toml())
        sim, extra = Simulation.load(ck)
        # Bit-identical continuation holds on the same device; another device continues the
        # same physics with its own rounding.
        sim.engine = sim.engine.model_copy(
            update={"threads": cfg.engine.threads, "device": cfg.engine.device}
        )
        flow_start = int(extra["flow_start"])
        thermo = ThermoWriter(out / "thermo.csv", resume_step=sim.step)
        zmax = float(extra["prof_meta"][3] * extra["prof_meta"][4])
        sampler = _sampler(cfg, out, zmax)
        sampler.restore(extra)
        lifetimes = ContactLifetimes(*extra["lt_meta"][:3], contact_range=1.01)
        lifetimes.restore(extra)
        lt_new = max(cfg.run.steps - int(round(cfg.output.lifetime_time / cfg.run.dt)), 0)
        if extending and sim.step - flow_start < lt_new:
            # The lifetimes belong to the last lifetime_time of the flow: sample them afresh
            # before the new end.
            lifetimes = ContactLifetimes(*extra["lt_meta"][:3], contact_range=1.01)
    else:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "config.toml", cfg.to_toml())
        atomic_write_text(out / "thermo_units.json", json.dumps(THERMO_UNITS, indent=1))
        atomic_write_text(out / "profile_units.json", json.dumps(PROFILE_UNITS, indent=1))
        # Nothing of an earlier run may survive (--overwrite): its files would mix with ours.
        stale = ("profiles.csv", "contact_lifetimes.csv", "final.npz", "final.lammpstrj",
                 "blowup.txt", "analysis_error.txt", "checkpoint.npz", "settled.npz")
        for name in stale:
            (out / name).unlink(missing_ok=True)
        for sub in ("dumps", "analysis"):
            if (out / sub).is_dir():
                shutil.rmtree(out / sub)
        thermo = ThermoWriter(out / "thermo.csv")
        n_flow = cfg.geometry.n_flowing()
        bar = _Progress(int(cfg.run.settle_max_time / cfg.run.dt), n_flow, "settle", progress)

        def on_settle(s: Simulation, ke: float) -> None:
            thermo.write(thermo_row(s, "settle"))
            bar.update(s.step, s, ke)

        sim, info = build_chute(cfg, progress=on_settle)
        bar.close()
        atomic_write_text(out / "setup.json", json.dumps(info, indent=1))
        tilt(sim, cfg.run.theta)
        flow_start = sim.step
        # Bins reach 10 d above the settled bed: flows dilate; saltating grains are left out.
        top = float(sim.positions[:, 2].max())
        sampler = _sampler(cfg, out, top + 10.0)
        o = cfg.output
        bed = top - info["base_top"]
        zlo = o.lifetime_zlo if o.lifetime_zlo is not None else info["base_top"] + 0.2 * bed
        zhi = o.lifetime_zhi if o.lifetime_zhi is not None else info["base_top"] + 0.4 * bed
        lifetimes = ContactLifetimes(zlo, zhi, o.lifetime_every * cfg.run.dt)
        sim.save(out / "settled.npz", flow_start=flow_start, **sampler.state(), **lifetimes.state())
        sim.save(ck, flow_start=flow_start, **sampler.state(), **lifetimes.state())
        if cfg.output.dump_every:
            write_dump(sim, out / "dumps" / f"dump.{sim.step}.lammpstrj")

    o = cfg.output
    total = cfg.run.steps
    # Contact lifetimes are sampled over the last lifetime_time tau of the flow.
    lt_steps = int(round(o.lifetime_time / cfg.run.dt))
    lt_start = max(total - lt_steps, 0) if lt_steps else total
    bar = _Progress(total, sim.n, "flow  ", progress)
    try:
        while sim.step - flow_start < total:
            done = sim.step - flow_start
            if stop_after is not None and done >= stop_after:
                raise KeyboardInterrupt
            every = o.lifetime_every if done >= lt_start else o.sample_every
            chunk = min(every - done % every, total - done)
            if done < lt_start:
                chunk = min(chunk, lt_start - done)
            sim.run(chunk)
            done = sim.step - flow_start
            if done > lt_start and done % o.lifetime_every == 0:
                lifetimes.sample(sim)
            if done % o.sample_every == 0:
                sampler.sample(sim)
            if done % o.thermo_every and done != total:
                continue
            sim.check()
            row = thermo_row(sim, "flow")
            thermo.write(row)
            bar.update(done, sim, float(row["ke_per_grain"]))  # type: ignore[arg-type]
            if done % o.checkpoint_every == 0 or done == total:
                sim.save(ck, flow_start=flow_start, **sampler.state(), **lifetimes.state())
            if o.dump_every and (done % o.dump_every == 0):
                write_dump(sim, out / "dumps" / f"dump.{sim.step}.lammpstrj")
    finally:
        thermo.close()
        bar.close()
    sim.save(out / "final.npz", flow_start=flow_start, **sampler.state(), **lifetimes.state())
    write_dump(sim, out / "final.lammpstrj")
    _write_lifetimes(out / "contact_lifetimes.csv", lifetimes)
    if analyze and sampler.n_windows >= 1:
        from .analyze import analyze_run

        try:
            analyze_run(out)
        except Exception as err:  # the run's data stand; say why the analysis did not
            atomic_write_text(out / "analysis_error.txt", f"{type(err).__name__}: {err}\n")
            print(f"chuteflow: analysis failed ({err}); see analysis_error.txt", file=sys.stderr)
    return out


def same_config(run_dir: str | Path, cfg: Config, extend: bool = False) -> bool:
    """Whether ``run_dir/config.toml`` is ``cfg`` up to the settings a resume may change
    (engine threads and device; with ``extend``, also a run.steps at least the saved one)."""
    saved = from_dict(_toml_load(Path(run_dir) / "config.toml"))
    free: dict[str, set[str]] = {"engine": {"threads", "device"}}
    if extend:
        if cfg.run.steps < saved.run.steps:
            return False
        free["run"] = {"steps"}
    return saved.model_dump(exclude=free) == cfg.model_dump(exclude=free)


def _write_lifetimes(path: Path, lt: ContactLifetimes) -> None:
    closed, opened = lt.closed_durations, lt.open_durations
    rows = [f"{d:.6g},0" for d in closed] + [f"{d:.6g},1" for d in opened]
    atomic_write_text(
        path,
        f"# contacts (centres within 1.01 d) with midpoint in {lt.zlo:.3f} <= z <= {lt.zhi:.3f} d;"
        f" sampled every {lt.interval:g} tau over {lt.samples} samples\n"
        "duration,still_open\n" + "\n".join(rows) + "\n",
    )


def _sampler(cfg: Config, out: Path, zmax: float) -> ProfileSampler:
    o = cfg.output
    return ProfileSampler(zmax, o.profile_dz, o.profile_window, out / "profiles.csv")


def _toml_load(path: Path) -> dict:
    from .config import tomllib

    return tomllib.loads(path.read_text())
