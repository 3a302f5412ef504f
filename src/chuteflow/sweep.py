"""Sweeps: many runs (each a ``chuteflow run`` plus its analysis) over configuration keys, on Dask.

A sweep file (TOML)::

    base = "quick"                 # a preset name, or a configuration file (relative to this one)
    [set]                          # overrides for every member
    "run.steps" = 200000
    [grid]                         # the Cartesian product of these lists
    "contact.A" = [0.0, 0.04, 0.08]
    "run.seed" = [1, 2]
    [[member]]                     # and/or members one by one
    name = "steep"                 # optional; made from the varied keys otherwise
    studies = ["theta"]            # optional labels (``chuteflow paper`` uses them)
    set = { "run.theta" = 26.0, "contact.A" = 0.04 }
    [[member]]
    name = "steep-A0.06"
    start_from = "steep"           # optional: continue from that member's final state
    set = { "run.theta" = 26.0, "contact.A" = 0.06 }

Output directory::

    sweep.toml              the sweep as run (every member written out)
    sweep.csv               one row per member: status, the varied keys, the summary numbers
    members/NAME/           a run directory (see :mod:`chuteflow.runner`) and member.json

A member with ``start_from`` runs after the member it names and starts from its final state
(``run.start_from``; the same geometry), e.g. a ramp in A at fixed theta, each member
continuing the steady flow of the one before. A member is *done* when its ``member.json`` says
so; a rerun skips it. One that was interrupted resumes from its checkpoint; one that failed is
tried again. Each member's configuration is validated before any work starts.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import re
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from .config import Config, ConfigError, apply_overrides, from_dict, load, tomllib
from .files import atomic_write_text, write_csv
from .results import TABLE_KEYS, lookup


@dataclass
class Member:
    """One run of a sweep: its name, overrides (``"section.key" -> value``), validated config."""

    name: str
    overrides: dict[str, Any]
    config: Config
    studies: list[str] = field(default_factory=list)
    start_from: str | None = None  # the member whose final state this one continues

    @property
    def cost(self) -> float:
        """Grain-steps of the flow phase, at most (for progress and ETA)."""
        return float(self.config.geometry.n_flowing() * self.config.run.flow_steps)


@dataclass
class Sweep:
    """A validated sweep: the base configuration and its members."""

    base: Config
    members: list[Member]
    base_name: str = "quick"
    common: dict[str, Any] = field(default_factory=dict)

    @property
    def varied_keys(self) -> list[str]:
        """The override keys whose value differs between members (the sweep's axes)."""
        keys: list[str] = []
        for m in self.members:
            keys += [k for k in m.overrides if k not in keys]
        return [k for k in keys
                if len({json.dumps(_config_value(m.config, k)) for m in self.members}) > 1]

    def to_toml(self) -> str:
        """The sweep with every member written out (what ``chuteflow sweep`` reads back)."""
        doc: dict[str, Any] = {"base": self.base_name}
        if self.common:
            doc["set"] = dict(self.common)
        doc["member"] = []
        for m in self.members:
            row: dict[str, Any] = {"name": m.name}
            if m.studies:
                row["studies"] = list(m.studies)
            if m.start_from:
                row["start_from"] = m.start_from
            row["set"] = {k: v for k, v in m.overrides.items()
                          if k not in self.common or self.common[k] != v}  # fmt: skip
            doc["member"].append(row)
        return tomli_w.dumps(doc)


def _short(key: str) -> str:
    return key.split(".")[-1]


def _member_name(over: dict[str, Any], varied: list[str]) -> str:
    parts = [f"{_short(k)}={over[k]:g}" if isinstance(over[k], float) else f"{_short(k)}={over[k]}"
             for k in varied if k in over]  # fmt: skip
    return re.sub(r"[^A-Za-z0-9._=+-]", "-", "_".join(parts) or "member")


def make_sweep(base: str | Path | Config, members: list[dict[str, Any]],
               common: dict[str, Any] | None = None, where: str = "sweep") -> Sweep:  # fmt: skip
    """Build and validate a sweep. ``members``: dicts with ``set`` (overrides) and optionally
    ``name`` and ``studies``. Every configuration is validated here, before any work."""
    common = dict(common or {})
    if isinstance(base, Config):
        base_cfg, base_name = base, base.preset or "quick"
    else:
        base_name = str(base)
        base_cfg = load(base_name) if base_name.endswith(".toml") else load(None, base_name)
    raw = [{**common, **dict(m.get("set", {}))} for m in members]
    varied = []
    for over in raw:
        for k, v in over.items():
            if k not in varied and any(o.get(k, v) != v or k not in o for o in raw):
                varied.append(k)
    out: list[Member] = []
    seen: dict[str, int] = {}
    for i, (m, over) in enumerate(zip(members, raw, strict=True)):
        name = m.get("name") or _member_name(over, varied)
        if not re.fullmatch(r"[A-Za-z0-9._=+-]+", name):
            raise ConfigError(f"{where}: member name {name!r}: use letters, digits and ._=+-")
        if name in seen:
            if m.get("name"):
                raise ConfigError(f"{where}: two members are called {name!r}")
            name = f"{name}_{i}"
        seen[name] = i
        try:
            cfg = apply_overrides(base_cfg, over, where=f"{where} member {name}:")
        except ConfigError as err:
            raise ConfigError(f"{where}, member {name!r}: {err}") from None
        studies = m.get("studies", [])
        if isinstance(studies, str):
            studies = [studies]
        out.append(Member(name, over, cfg, list(studies), m.get("start_from")))
    if not out:
        raise ConfigError(f"{where}: no members (give [grid] lists or [[member]] tables)")
    _check_chains(out, where)
    return Sweep(base_cfg, out, base_name, common)


def _check_chains(members: list[Member], where: str) -> None:
    """``start_from`` names another member of the same geometry, and no chain loops."""
    by = {m.name: m for m in members}
    for m in members:
        seen = [m.name]
        p = m
        if m.start_from is None and m.config.run.replicate != (1, 1):
            raise ConfigError(f"{where}, member {m.name!r}: run.replicate tiles a parent's "
                              "final state: give the member a start_from")  # fmt: skip
        while p.start_from is not None:
            if p.start_from not in by:
                raise ConfigError(f"{where}, member {p.name!r}: start_from = {p.start_from!r} "
                                  "is not a member of this sweep")  # fmt: skip
            why = by[p.start_from].config.geometry.continuation_mismatch(
                p.config.geometry, *p.config.run.replicate)
            if why:
                raise ConfigError(f"{where}, member {p.name!r}: start_from = {p.start_from!r}: "
                                  f"{why}")  # fmt: skip
            p = by[p.start_from]
            if p.name in seen:
                raise ConfigError(f"{where}: start_from loops: {' -> '.join(seen + [p.name])}")
            seen.append(p.name)


def _parents_first(todo: list[Member]) -> list[Member]:
    """``todo`` with every member after the member it continues (stable otherwise)."""
    names = {m.name for m in todo}
    out: list[Member] = []
    placed: set[str] = set()
    pending = list(todo)
    while pending:
        for m in pending:
            if m.start_from not in names or m.start_from in placed:
                out.append(m)
                placed.add(m.name)
                pending.remove(m)
                break
    return out


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file (module docstring)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"{path}: cannot read the sweep: {err}") from None
    unknown = set(data) - {"base", "set", "grid", "member"}
    if unknown:
        raise ConfigError(f"{path}: unknown keys {sorted(unknown)} (allowed: base, set, grid, "
                          "member)")  # fmt: skip
    base = data.get("base", "quick")
    if str(base).endswith(".toml") and not Path(base).is_absolute():
        base = str(path.parent / base)
    grid = data.get("grid", {})
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise ConfigError(f"{path}: grid key {k!r} needs a non-empty list of values")
    members: list[dict[str, Any]] = []
    if grid:
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            members.append({"set": dict(zip(keys, combo, strict=True))})
    for m in data.get("member", []):
        bad = set(m) - {"name", "studies", "set", "start_from"}
        if bad:
            raise ConfigError(f"{path}: [[member]] keys {sorted(bad)} unknown (name, studies, "
                              "set, start_from)")  # fmt: skip
        members.append(m)
    return make_sweep(base, members, data.get("set", {}), where=str(path))


# --- running ------------------------------------------------------------------------------------


def member_status(run_dir: str | Path) -> dict[str, Any]:
    """The member's ``member.json`` (``{"status": "pending"}`` when there is none)."""
    f = Path(run_dir) / "member.json"
    if not f.exists():
        return {"status": "pending"}
    try:
        return json.loads(f.read_text())
    except (OSError, ValueError):
        return {"status": "pending"}


def run_member(run_dir: str, cfg_data: dict[str, Any], threads: int,
               after: Any = None) -> dict[str, Any]:  # fmt: skip
    """Run (or resume) one member in ``run_dir``; never raises for a failed run: the error is
    recorded in ``member.json`` and ``error.txt`` and returned. Runs inside Dask workers.
    ``after`` is the result of the member this one continues (Dask waits for it)."""
    import numba

    from .runner import run_job

    # A kernel compiled mid-run (a stale on-disk cache) makes Numba read NUMBA_NUM_THREADS
    # again, and refuse a value other than the pool it launched: pin it to that pool.
    os.environ["NUMBA_NUM_THREADS"] = str(numba.config.NUMBA_NUM_THREADS)
    d = Path(run_dir)
    d.mkdir(parents=True, exist_ok=True)
    cfg = apply_overrides(from_dict(cfg_data), {"engine.threads": threads})
    resume = (d / "checkpoint.npz").exists() and (d / "config.toml").exists()
    info: dict[str, Any] = {"status": "running", "resumed": resume, "started": time.time(),
                            "pid": os.getpid(), "threads": threads}  # fmt: skip
    atomic_write_text(d / "member.json", json.dumps(info, indent=1))
    t0 = time.perf_counter()
    try:
        run_job(cfg, d, resume=resume, progress=False, overwrite=not resume)
        info["status"] = "done"
        if (d / "analysis_error.txt").exists():
            info["analysis_error"] = (d / "analysis_error.txt").read_text().strip()
    except KeyboardInterrupt:
        raise
    except Exception as err:  # recorded; the sweep goes on with the other members
        info["status"] = "failed"
        info["error"] = f"{type(err).__name__}: {err}"
        atomic_write_text(d / "error.txt", traceback.format_exc())
    info["wall_s"] = time.perf_counter() - t0
    atomic_write_text(d / "member.json", json.dumps(info, indent=1))
    return info


def member_row(sweep: Sweep, m: Member, outdir: Path) -> dict[str, Any]:
    """One row of sweep.csv."""
    d = outdir / "members" / m.name
    st = member_status(d)
    row: dict[str, Any] = {"member": m.name, "status": st.get("status"),
                           "studies": " ".join(m.studies)}  # fmt: skip
    for k in sweep.varied_keys:
        row[k] = m.overrides.get(k, _config_value(m.config, k))
    row["n_grains"] = m.config.geometry.n_flowing()
    row["start_from"] = m.start_from
    halt = {}
    if (d / "halt.json").exists():
        halt = json.loads((d / "halt.json").read_text())
    row["flow_time"] = halt.get("flow_time", m.config.run.steps * m.config.run.dt)
    summary: dict[str, Any] = {}
    if (d / "analysis" / "summary.json").exists():
        summary = json.loads((d / "analysis" / "summary.json").read_text())
    for k in TABLE_KEYS:  # the results schema's table columns
        v = lookup(summary, k)
        row[k] = None if isinstance(v, (dict, list)) else v
    row["wall_s"] = st.get("wall_s")
    row["error"] = st.get("error") or st.get("analysis_error")
    return row


def _config_value(cfg: Config, key: str) -> Any:
    section, name = key.split(".", 1)
    return getattr(getattr(cfg, section), name, None)


def write_table(sweep: Sweep, outdir: Path) -> Path:
    """sweep.csv: one row per member (atomic), its columns the varied keys and the results
    schema's table keys."""
    write_csv(outdir / "sweep.csv", rows=[member_row(sweep, m, outdir) for m in sweep.members])
    return outdir / "sweep.csv"


def write_ke_panels(sweep: Sweep, outdir: Path, path: Path | None = None) -> Path | None:
    """Every member's KE against time with its averaging window, as small multiples
    (``ke_panels.png``) and the series behind them (``ke_panels.csv``: member, time [tau],
    KE per grain [m g d], in_window 0/1)."""
    from . import figures
    from .io import read_thermo

    path = path or outdir / "ke_panels"
    runs, rows = [], []
    for m in sweep.members:
        d = outdir / "members" / m.name
        if not (d / "thermo.csv").exists():
            continue
        th = read_thermo(d / "thermo.csv")
        f = d / "analysis" / "summary.json"
        s = json.loads(f.read_text()) if f.exists() else {}
        runs.append((m.name, th, s))
        win = s.get("steady_window") or [math.inf, -math.inf]
        flow = th["phase"] == "flow"
        for t, e in zip(th["time"][flow], th["ke_per_grain"][flow], strict=True):
            rows.append({"member": m.name, "time": float(t), "ke_per_grain": float(e),
                         "in_window": int(win[0] <= t <= win[1])})
    if not runs:
        return None
    figures.ke_panels(runs, path.with_suffix(".png"))
    write_csv(path.with_suffix(".csv"), rows=rows,
              names=("member", "time", "ke_per_grain", "in_window"))
    return path.with_suffix(".png")


def read_table(path: str | Path) -> list[dict[str, Any]]:
    """sweep.csv back as a list of dicts (numbers as floats, empty cells as None)."""
    out = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            row: dict[str, Any] = {}
            for k, v in r.items():
                if v == "":
                    row[k] = None
                else:
                    try:
                        row[k] = float(v)
                    except ValueError:
                        row[k] = v
            out.append(row)
    return out


def _check_previous(sweep: Sweep, outdir: Path) -> None:
    """Refuse, before any work, members whose directory holds a run of another configuration."""
    from .runner import same_config

    for m in sweep.members:
        d = outdir / "members" / m.name
        if (d / "config.toml").exists() and not same_config(d, m.config, extend=True):
            raise ConfigError(
                f"sweep: {d} holds a run of another configuration than member {m.name!r} "
                "(a larger run.steps, run.max_time or run.steady_windows would extend it; "
                "anything else may not change); use "
                "another -o DIR, or remove that directory"
            )


def _is_done(d: Path, m: Member) -> bool:
    """Finished, and at the member's length (a larger run.steps, run.max_time or
    run.steady_windows extends a finished run)."""
    from .runner import same_config

    return member_status(d).get("status") == "done" and same_config(d, m.config)


class _SweepProgress:
    """Sweep progress on stderr: members done/failed/running, elapsed time, ETA by grain-steps."""

    def __init__(self, total_cost: float, n: int, enabled: bool) -> None:
        self.total_cost, self.n, self.enabled = total_cost, n, enabled
        self.t0 = time.perf_counter()
        self.done_cost = 0.0
        self.done = self.failed = 0

    def update(self, m: Member, info: dict[str, Any]) -> None:
        self.done_cost += m.cost
        if info.get("status") == "done":
            self.done += 1
        else:
            self.failed += 1
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        eta = el * (self.total_cost - self.done_cost) / self.done_cost if self.done_cost else 0
        tail = f" ({info.get('error')})" if info.get("status") != "done" else ""
        sys.stderr.write(
            f"sweep: {self.done + self.failed}/{self.n} members ({self.failed} failed)  "
            f"last: {m.name} {info.get('status')} in {info.get('wall_s', 0):.0f} s{tail}  "
            f"elapsed {_hms(el)}  ETA {_hms(eta)}\n"
        )
        sys.stderr.flush()


def _hms(s: float) -> str:
    return time.strftime("%H:%M:%S", time.gmtime(max(s, 0.0)))


def default_layout(n_todo: int, workers: int | None = None,
                   threads: int | None = None) -> tuple[int, int]:  # fmt: skip
    """(workers, Numba threads per member) so that workers x threads fits the machine's cores:
    as many one-thread workers as there are members to run, up to the core count (independent
    runs scale better than threads inside one), then the spare cores go to threads."""
    cores = os.cpu_count() or 1
    if workers is None:
        workers = max(1, min(cores // (threads or 1), n_todo))
    if threads is None:
        threads = max(1, cores // workers)
    return workers, threads


def run_sweep(sweep: Sweep, outdir: str | Path, scheduler: str | None = None,
              workers: int | None = None, threads: int | None = None, serial: bool = False,
              progress: bool = True) -> Path:  # fmt: skip
    """Run every member that is not done; returns the path of sweep.csv.

    ``scheduler``: the address of a running Dask scheduler (e.g. dask-jobqueue on SLURM);
    otherwise a LocalCluster of ``workers`` processes with ``threads`` Numba threads each
    (:func:`default_layout`). ``serial`` runs the members one by one in this process (no Dask).
    """
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    for m in sweep.members:  # a continuation reads its parent's run directory
        if m.start_from is not None:
            parent = str((out / "members" / m.start_from).resolve())
            m.config = m.config.model_copy(
                update={"run": m.config.run.model_copy(update={"start_from": parent})})
    _check_previous(sweep, out)
    atomic_write_text(out / "sweep.toml", sweep.to_toml())
    todo = [m for m in sweep.members if not _is_done(out / "members" / m.name, m)]
    write_table(sweep, out)
    if progress:
        skipped = len(sweep.members) - len(todo)
        sys.stderr.write(f"sweep: {len(sweep.members)} members, {skipped} already done, "
                         f"{len(todo)} to run\n")  # fmt: skip
    if not todo:
        return out / "sweep.csv"
    # Largest first: the short members then fill the gaps at the end (better load balance);
    # a continuation after the member it continues.
    todo = _parents_first(sorted(todo, key=lambda m: -m.cost))
    workers, threads = default_layout(len(todo), workers, threads)
    bar = _SweepProgress(sum(m.cost for m in todo), len(todo), progress)
    args = [(str(out / "members" / m.name), m.config.model_dump(), threads) for m in todo]
    if serial:
        for m, a in zip(todo, args, strict=True):
            info = run_member(*a)
            write_table(sweep, out)
            bar.update(m, info)
    else:
        _run_dask(todo, args, out, sweep, bar, scheduler, workers, threads, progress)
    write_ke_panels(sweep, out)
    return out / "sweep.csv"


def _run_dask(todo: list[Member], args: list[tuple], out: Path, sweep: Sweep,
              bar: _SweepProgress, scheduler: str | None, workers: int, threads: int,
              progress: bool) -> None:  # fmt: skip
    import logging

    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        # One process per worker, one task at a time, Numba's thread pool sized to `threads`
        # (two spinning OpenMP pools on the same cores slow each other several times).
        env = {"NUMBA_NUM_THREADS": str(threads), "OMP_NUM_THREADS": str(threads)}
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR,
                               env=env)  # fmt: skip
        client = Client(cluster)
    if progress:
        sys.stderr.write(f"sweep: Dask {client.scheduler.address}, {workers if cluster else '?'} "
                         f"workers x {threads} threads\n")  # fmt: skip
    try:
        by_key = {}
        futures = []
        by_name = {}
        for m, a in zip(todo, args, strict=True):
            # A continuation waits for its parent's task (Dask passes the parent's result).
            after = by_name.get(m.start_from)
            f = client.submit(run_member, *a, after, key=f"member-{m.name}", pure=False)
            by_name[m.name] = f
            by_key[f.key] = m
            futures.append(f)
        for f in as_completed(futures):
            m = by_key[f.key]
            try:
                info = f.result()
            except Exception as err:  # the worker died (killed, out of memory): record it
                info = {"status": "failed", "error": f"worker lost: {type(err).__name__}: {err}"}
                d = out / "members" / m.name
                d.mkdir(parents=True, exist_ok=True)
                atomic_write_text(d / "member.json", json.dumps(info, indent=1))
            write_table(sweep, out)
            bar.update(m, info)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
