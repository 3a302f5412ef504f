"""The device check for a GPU machine: versions and a trivial kernel, every kernel compiled (a
rebuild included), CPU-vs-GPU parity, then grain-steps/s at the paper's H = 100 and H = 300.

    bash benchmarks/gpu_check.sh            # on the GPU machine: one command, under 8 minutes
    NUMBA_ENABLE_CUDASIM=1 python benchmarks/gpu_check.py --tiny   # every path, anywhere

The beds are made the way ``chuteflow run`` makes them (a random-packing base slice, grains on a
jittered lattice above it, settled under gravity normal to the base), with the settling on the
device, cut short by a wall-clock budget: each row says what the state was (contact pairs and
list pairs per grain, KE per grain). Two cases per size and A:

- ``settled``: that bed tilted to 22 deg, timed from rest;
- ``flowing``: the same packing given a Bagnold profile v_x = U (z / h)^(3/2), h the bed's
  height, with the surface speed U = 30 (h / 300)^(3/2) sqrt(g d) (an assumption: fast), so
  that the neighbour list is rebuilt as often as in a fast flow.

Timers are read after ``cuda.synchronize()``. Beside the rate: the host's reads of the device
per 1 000 steps, step kernels launched per step done (1.00: none for nothing), and ``wait``,
the share of the wall time the host spent waiting in those reads (near 1: the device is the
bottleneck; near 0: the launches are). The last column adds the profile sampler every 100
steps, on the device, as ``chuteflow run`` does. Per size, the step kernel and the rebuild
alone: microseconds on the device (timed by events while a spinning kernel keeps the device
busy as the host queues them) and to launch or queue them on the host; where the second is
the larger, launches bound the rate. Then the rate at three skins (the skin trades rebuilds
for list pairs; the best one depends on the device), and with the step kernel's registers
capped at 96 and 64 a thread (more threads an SM, and spills). ``--save-beds DIR`` writes
the settled beds (``bed_H100.npz`` ...) so that a later check can start from them
(``--beds DIR``). Last, ``chuteflow run --device cuda`` as a user runs it (``job``): the quick
bed poured, settled and run 5 tau on the device, its analysis, its time and its steps on the
device counted (``--no-job`` leaves it out, ``--job-dir`` keeps its files).
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
from numba import cuda  # a module global: the simulator swaps it inside kernels

SKINS = (0.1, 0.2, 0.3)  # [d]; 0.1 is the default (config.EngineConfig.skin)


def say(*args: object) -> None:
    print(*args, flush=True)


def preamble() -> None:
    import numba

    import chuteflow

    def ver(name: str) -> str:
        try:
            return md.version(name)
        except md.PackageNotFoundError:
            return "not installed"

    import pydantic

    say(f"python {sys.version.split()[0]}, numpy {np.__version__}, numba {numba.__version__}, "
        f"numba-cuda {ver('numba-cuda')}, pydantic {pydantic.__version__}")  # fmt: skip
    say(f"pydantic from {Path(pydantic.__file__).parent}")
    say(f"chuteflow from {Path(chuteflow.__file__).parent}")
    say(f"simulator: {os.environ.get('NUMBA_ENABLE_CUDASIM', '0') == '1'}")
    if not cuda.is_available():
        raise SystemExit("gpu_check: numba.cuda sees no GPU (cuda.is_available() is False)")
    cuda.detect()

    a = cuda.to_device(np.arange(64.0))
    add_one[1, 64](a)
    cuda.synchronize()
    if not np.array_equal(a.copy_to_host(), np.arange(64.0) + 1.0):
        raise SystemExit("gpu_check: the trivial kernel gave a wrong result")
    say("trivial kernel: ok")


def warm_up() -> None:
    """Compile every kernel before any timing: steps, a rebuild on the device, the samplers."""
    from chuteflow import Simulation
    from chuteflow.measure import ProfileSampler

    rng = np.random.default_rng(3)
    g = np.stack(np.meshgrid(np.arange(4), np.arange(4), np.arange(2), indexing="ij"), -1)
    x = 0.6 + 1.05 * g.reshape(-1, 3)
    v = rng.normal(0.0, 2.0, x.shape)  # fast: the skin is crossed within a few steps
    sim = Simulation.from_grains(x, v, box=(4.2, 4.2), device="cuda", A=0.8, skin=0.02)
    sim.run(40)
    sampler = ProfileSampler(10.0, 1.0, 10**9)
    sampler.sample(sim)
    cuda.synchronize()
    if sim.n_rebuilds < 1:
        raise SystemExit("gpu_check: the warm-up made no rebuild on the device")
    say(f"warm-up: kernels compiled, {sim.n_rebuilds} device rebuilds")


@cuda.jit
def add_one(a):
    i = cuda.grid(1)
    if i < a.shape[0]:
        a[i] += 1.0


def make_bed(Lx: float, Ly: float, n: int, seed: int = 1):
    """Base slice and ``n`` grains on a jittered lattice above it (``setup.build_chute``'s
    pieces, the lattice closer: less to fall)."""
    from chuteflow.config import EngineConfig
    from chuteflow.setup import fill, make_base

    rng = np.random.default_rng(seed)
    base, _ = make_base(Lx, Ly, 1.2, rng, EngineConfig(threads=0))
    grains = fill(base, Lx, Ly, n, rng, spacing=1.02)
    x = np.vstack([base, grains])
    frozen = np.arange(len(x)) < len(base)
    v = np.zeros_like(x)
    v[~frozen] = rng.normal(0.0, 0.1, (n, 3))
    return x, v, frozen


def settle_on_device(x, v, frozen, box, budget_s: float, chunk: int):
    """Settle with strong damping and no friction (as the base is made) under 4 g (half the
    fall time; overlaps under 1 % at H = 300), then under g, until the KE per grain is below
    1e-3 or the wall-clock budget is spent. Returns the positions, the KE and the time."""
    from chuteflow import Simulation

    sim = Simulation.from_grains(x, v, frozen=frozen, box=box, device="cuda", mu=0.0,
                                 gamma_n=200.0, gravity=(0.0, 0.0, -4.0))  # fmt: skip
    t0, ke = time.perf_counter(), math.inf
    nmob = max(int((~frozen).sum()), 1)
    for share, g, ke_end in ((0.8, 4.0, 4e-3), (1.0, 1.0, 1e-3)):
        sim.set_gravity((0.0, 0.0, -g))
        while True:  # at least one chunk of each
            sim.run(chunk)
            ke = sum(sim.kinetic_energy()) / nmob
            if ke < ke_end or time.perf_counter() - t0 > share * budget_s:
                break
    return sim.positions, ke, sim.time


def flowing_velocities(x, frozen) -> np.ndarray:
    z0 = float(x[frozen, 2].max()) if frozen.any() else 0.0
    h = max(float(x[~frozen, 2].max()) - z0, 1.0)
    U = 30.0 * (h / 300.0) ** 1.5
    v = np.zeros_like(x)
    zz = np.clip((x[~frozen, 2] - z0) / h, 0.0, 1.0)
    v[~frozen, 0] = U * zz**1.5
    return v


def small_bed(n_side: int):
    """Three jittered layers of n_side x n_side grains over a frozen base layer, moving at
    random: positions, velocities, frozen flags and the box's side."""
    rng = np.random.default_rng(0)
    g = np.stack(np.meshgrid(*(np.arange(k) for k in (n_side, n_side, 3)), indexing="ij"), -1)
    xs = 0.5 + 1.02 * g.reshape(-1, 3) + rng.uniform(-0.01, 0.01, (g.size // 3, 3)) + [0, 0, 1]
    bg = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij"), -1)
    xb = np.column_stack([bg.reshape(-1, 2) * 1.02 + 0.5, np.zeros(bg.size // 2)])
    X = np.vstack([xb, xs])
    fr = np.arange(len(X)) < len(xb)
    V = np.zeros_like(X)
    V[~fr] = rng.normal(0, 0.3, (int((~fr).sum()), 3))
    return X, V, fr, 1.02 * n_side


def parity(n_side: int, steps: int) -> float:
    """Max |dx| between a CPU and a GPU run of a small cohesive bed, rebuilds included."""
    from chuteflow import Simulation

    X, V, fr, L = small_bed(n_side)
    kw = dict(frozen=fr, box=(L, L), gravity=(0.4, 0.0, -0.9), A=0.8, skin=0.02)
    a = Simulation.from_grains(X, V, **kw).run(steps)
    b = Simulation.from_grains(X, V, device="cuda", **kw).run(steps)
    if a.n_rebuilds != b.n_rebuilds:
        raise SystemExit(f"gpu_check: rebuilds differ, CPU {a.n_rebuilds}, GPU {b.n_rebuilds}")
    return float(np.abs(a.positions - b.positions).max())


@cuda.jit
def spin(out, n):
    # One thread busy for n dependent multiply-adds: work for the device while the host queues
    # what an event pair then times alone.
    if cuda.grid(1) == 0:
        acc = out[0]
        for _ in range(n):
            acc = acc * 0.999999 + 1.0
        out[0] = acc


def device_time(queue, n_spin: int) -> tuple[float, float, bool]:
    """(device seconds, host seconds, trusted) of what ``queue()`` launches. The device is kept
    busy (``spin``) while the host queues it, so the events around it time the device's work
    alone; trusted is False if the queueing outlasted the spin (then the time includes the
    host's gaps: an upper bound)."""
    buf = cuda.to_device(np.zeros(1))
    spin[1, 1](buf, 1)  # compiled before the events (the spin's own time is compared below)
    before, start, end = cuda.event(), cuda.event(), cuda.event()
    cuda.synchronize()
    before.record()
    spin[1, 1](buf, n_spin)
    start.record()
    t0 = time.perf_counter()
    queue()
    host = time.perf_counter() - t0
    end.record()
    end.synchronize()
    spun = before.elapsed_time(start) / 1e3
    return start.elapsed_time(end) / 1e3, host, host < spun


def tilted(x, v, frozen, box, A: float, **kw):
    """The bed on the device, tilted to 22 deg."""
    from chuteflow import Simulation

    th = math.radians(22.0)
    return Simulation.from_grains(x, v, frozen=frozen, box=box, device="cuda", A=A,
                                  gravity=(math.sin(th), 0.0, -math.cos(th)), **kw)  # fmt: skip


def phases(x, v, frozen, box, A: float, reps: int, n_spin: int) -> dict[str, float]:
    """The step kernel and the rebuild alone: microseconds on the device and to queue them."""
    from chuteflow.engine.cuda import GATHER_HALF_KICK, ST_DUE, ST_FLAGS

    sim = tilted(x, v, frozen, box, A)
    sim.run(10)
    eng = sim.backend
    d = eng.d

    def steps() -> None:  # forces and a half kick, no drift: no rebuild falls due
        s = d["plane"]
        for _ in range(reps):
            eng._step_kernel(d["grain2"], d["frozen"], d["fstart"], d["fent"], d["hist2"],
                             eng.cst, s, GATHER_HALF_KICK, 0, d["st"])  # fmt: skip
            s = 1 - s

    def rebuilds() -> None:
        for _ in range(reps // 10):
            eng.list.rebuild(d, eng.c, -1)
        sim.ref_step = sim.step  # the device state is the list's (each advance reads it)

    dev_s, host_s, ok_s = device_time(steps, n_spin)
    dev_r, host_r, ok_r = device_time(rebuilds, n_spin)
    st = d["st"].copy_to_host()
    if st[ST_FLAGS] or st[ST_DUE] < 0:
        raise SystemExit(f"gpu_check: a timed rebuild overflowed its buffers (status {st})")
    nr = max(reps // 10, 1)
    return {"step_device_us": 1e6 * dev_s / reps, "step_host_us": 1e6 * host_s / reps,
            "rebuild_device_us": 1e6 * dev_r / nr, "rebuild_host_us": 1e6 * host_r / nr,
            "trusted": ok_s and ok_r}


def job(tiny: bool, out: Path) -> bool:
    """``chuteflow run --device cuda`` to its analysis, as a user runs it: the quick preset's
    bed poured, settled, tilted and run briefly, every sampler and writer of the runner on the
    device. Under ``--tiny`` a 4 x 4 x 3 d bed is poured on the CPU (the base's packing takes
    50 000 steps) and continued on the device (``run.start_from``). Says how long it took and
    whether the analysis read its files; False where any of it failed."""
    import traceback

    from chuteflow import preset
    from chuteflow.analyze import analyze_run
    from chuteflow.engine import cuda as gpu
    from chuteflow.io import read_segments
    from chuteflow.runner import run_job

    on_device = [0]  # steps the device was asked for: the job must not fall back on the CPU
    plain = gpu.CudaBackend.advance

    def counted(self, steps: int) -> None:
        on_device[0] += steps
        plain(self, steps)

    every = ({"thermo_every": 5, "sample_every": 5, "profile_window": 2, "checkpoint_every": 10,
              "lifetime_every": 2, "lifetime_time": 0.001} if tiny else
             {"thermo_every": 1000, "sample_every": 100, "profile_window": 100,
              "checkpoint_every": 25_000, "lifetime_every": 20, "lifetime_time": 1.0})
    over = {"run": {"until": "steps", "steps": 20 if tiny else 50_000,
                    "settle_max_time": 0.002 if tiny else 2.0},
            "output": {**every, "dump_every": 0}, "engine": {"device": "cuda"}}
    try:
        if tiny:
            over["geometry"] = {"Lx": 4.0, "Ly": 4.0, "H": 3.0}
            cpu = {**over, "engine": {"device": "cpu"},
                   "run": {**over["run"], "settle_max_time": 0.3}}
            parent = run_job(preset("quick", **cpu), out.parent / "parent", progress=False,
                             analyze=False)  # fmt: skip
            over["run"]["start_from"] = str(parent)
        t0 = time.perf_counter()
        gpu.CudaBackend.advance = counted
        try:
            run_job(preset("quick", **over), out, progress=False, analyze=False)
        finally:
            gpu.CudaBackend.advance = plain
        t_run = time.perf_counter() - t0
        if on_device[0] < over["run"]["steps"]:
            raise RuntimeError(f"{on_device[0]} of the flow's {over['run']['steps']} steps ran "
                               "on the device")  # fmt: skip
        seg = read_segments(out)[-1]  # what the run says it ran on
        if seg["device"] != "cuda":
            raise RuntimeError(f"segments.csv says the flow ran on {seg['device']}")
        analyze_run(out)
        t_all = time.perf_counter() - t0
        th = np.genfromtxt(out / "thermo.csv", delimiter=",", names=True, dtype=None,
                           encoding="utf-8")  # fmt: skip
        flow = th["phase"] == "flow"
        n = int(np.load(out / "final.npz")["x"].shape[0])
    except Exception as err:  # the table above stands; say what broke
        say(f"job: FAILED: {type(err).__name__}: {err}")
        traceback.print_exc(file=sys.stdout)
        return False
    how = "continued on the device from a CPU run" if tiny else "poured and settled on the device"
    say(f"job: chuteflow run --device cuda, {n} grains {how}, then {over['run']['steps']} steps "
        f"of flow ({on_device[0]} steps on the device; KE/grain "
        f"{th['ke_per_grain'][flow][-1]:.3g}) in {t_run:.1f} s, set-up and compiling included "
        f"(segments.csv: {seg['processor']}, {float(seg['grain_steps_per_s']):.3g} grain-steps/s "
        f"over the flow); the analysis {t_all - t_run:.1f} s: ok ({out})")  # fmt: skip
    return True


def timed(x, v, frozen, box, A: float, steps: int, sample_every: int,
          skin: float | None = None, max_registers: int = 0,
          warm_steps: int = 50) -> dict[str, float]:  # fmt: skip
    from chuteflow.measure import ProfileSampler

    sim = tilted(x, v, frozen, box, A, **({} if skin is None else {"skin": skin}))
    sim.backend.max_registers = max_registers  # compiled at the first step, before the timer
    sim.run(warm_steps)  # the first upload and a few steps outside the timing
    sampler = ProfileSampler(float(x[:, 2].max()) + 10.0, 1.0, 10**9) if sample_every else None
    eng = sim.backend
    r0, reads0, launched0, wait0 = sim.n_rebuilds, eng.reads, eng.launched, eng.wait_s
    cuda.synchronize()
    t0 = time.perf_counter()
    if sampler is None:
        sim.run(steps)
    else:
        for _ in range(max(steps // sample_every, 1)):
            sim.run(sample_every)
            sampler.sample(sim)
    cuda.synchronize()
    wall = time.perf_counter() - t0
    done = steps if sampler is None else max(steps // sample_every, 1) * sample_every
    n = sim.n
    out = {"rate": n * done / wall, "rebuilds_per_1000": 1000.0 * (sim.n_rebuilds - r0) / done,
           "pairs_per_grain": eng.npair / n, "reads_per_1000": 1000.0 * (eng.reads - reads0) / done,
           "launches_per_step": (eng.launched - launched0) / done,
           "wait_share": (eng.wait_s - wait0) / wall}  # fmt: skip
    out["contacts_per_grain"] = sim.contact_count() / n  # reads the host copy: after the timer
    out["ke_per_grain"] = sum(sim.kinetic_energy()) / max(int((~sim.frozen).sum()), 1)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--tiny", action="store_true", help="small sizes (the simulator's check)")
    ap.add_argument("--steps", type=int, default=2000, help="timed steps per row")
    ap.add_argument("--settle-budget", type=float, default=45.0,
                    help="wall seconds of device settling per size")  # fmt: skip
    ap.add_argument("--beds", type=Path, help="start from the beds a --save-beds run wrote")
    ap.add_argument("--save-beds", type=Path, help="write the settled beds here")
    ap.add_argument("--job-dir", type=Path, help="where the chuteflow run job writes (a temporary "
                    "folder by default)")  # fmt: skip
    ap.add_argument("--no-job", action="store_true", help="leave out the chuteflow run job")
    a = ap.parse_args()
    t_start = time.perf_counter()
    preamble()
    warm_up()
    tol = 1e-6
    dev = parity(4 if a.tiny else 8, 30 if a.tiny else 400)
    ok = dev <= tol
    say(f"parity, cohesive bed (A = 0.8), CPU vs GPU: max |dx| = {dev:.3e} d "
        f"({'ok' if ok else 'FAILED'}: at most {tol:g})")  # fmt: skip
    sizes = {"H100": 42_000, "H300": 125_000} if not a.tiny else {"tiny": 48}  # grains
    L = (40.0, 10.0) if not a.tiny else (4.0, 4.0)
    steps = a.steps if not a.tiny else 20
    every = 100 if not a.tiny else 10
    # Under the simulator a step costs seconds: 5 steps compile and upload as well as 50.
    warm = {"warm_steps": 5} if a.tiny else {}
    say(f"{'system':>6} {'grains':>7} {'case':>8} {'A':>4} {'pairs/gr':>8} {'contacts/gr':>11} "
        f"{'reb/1000':>8} {'reads/1000':>10} {'launch/step':>11} {'wait':>5} {'KE/grain':>9} "
        f"{'grain-steps/s':>14} {'+ profiles/100':>15}")  # fmt: skip
    beds = {}
    goal = {}  # grain-steps/s of the largest bed flowing at A = 0.8, by its setting
    for name, n in sizes.items():
        bed_file = a.beds / f"bed_{name}.npz" if a.beds else None
        if bed_file is not None and bed_file.exists():
            b = np.load(bed_file)
            x, frozen, note = b["x"], b["frozen"], f"from {bed_file}"
        else:
            x0, v0, frozen = make_bed(*L, n)
            x, ke, t = settle_on_device(x0, v0, frozen, L, 2.0 if a.tiny else a.settle_budget,
                                        50 if a.tiny else 2000)  # fmt: skip
            note = f"settled {t:.1f} tau on the device, KE/grain {ke:.2e}"
            if a.save_beds is not None:
                a.save_beds.mkdir(parents=True, exist_ok=True)
                np.savez_compressed(a.save_beds / f"bed_{name}.npz", x=x, frozen=frozen)
        say(f"# {name}: {len(x)} grains, {note}")
        for case in ("settled", "flowing"):
            v = np.zeros_like(x) if case == "settled" else flowing_velocities(x, frozen)
            for A in (0.0, 0.8):
                r = timed(x, v, frozen, L, A, steps, 0, **warm)
                rs = timed(x, v, frozen, L, A, steps, every, **warm)
                if case == "flowing" and A == 0.8:
                    goal = {"the table's row": r["rate"]}  # the last size's stays
                say(f"{name:>6} {len(x):7d} {case:>8} {A:4.1f} {r['pairs_per_grain']:8.2f} "
                    f"{r['contacts_per_grain']:11.2f} {r['rebuilds_per_1000']:8.1f} "
                    f"{r['reads_per_1000']:10.1f} {r['launches_per_step']:11.2f} "
                    f"{r['wait_share']:5.2f} "
                    f"{r['ke_per_grain']:9.3g} {r['rate']:14.3e} {rs['rate']:15.3e}")
        beds[name] = (x, frozen)
        p = phases(x, flowing_velocities(x, frozen), frozen, L, 0.8, 20 if a.tiny else 100,
                   10 if a.tiny else 20_000_000)  # fmt: skip
        say(f"phases, {name} flowing, A = 0.8: a step {p['step_device_us']:.1f} us on the "
            f"device, {p['step_host_us']:.1f} us to launch; a rebuild "
            f"{p['rebuild_device_us']:.0f} us on the device, {p['rebuild_host_us']:.0f} us to "
            f"queue{'' if p['trusted'] else ' (device times: upper bounds, the spin was short)'}")
    # The skin trades rebuilds against list pairs; the best one depends on the device.
    name = list(sizes)[-1]
    x, frozen = beds[name]
    v = flowing_velocities(x, frozen)
    for skin in SKINS[:2] if a.tiny else SKINS:  # the tiny box is too narrow for 0.3
        r = timed(x, v, frozen, L, 0.8, steps, 0, skin=skin, **warm)
        goal[f"skin {skin:.2f} d"] = r["rate"]
        say(f"skin {skin:.2f} d, {name} flowing, A = 0.8: {r['pairs_per_grain']:.2f} pairs/grain, "
            f"{r['rebuilds_per_1000']:.1f} rebuilds/1000, {r['rate']:.3e} grain-steps/s")
    # Fewer registers a thread fill an SM with more threads, at the cost of spills
    # (benchmarks/gpu_compile.py: 118 registers, a quarter of an SM; 96 and 64 spill).
    for cap in (0, 96, 64):
        r = timed(x, v, frozen, L, 0.8, steps, 0, max_registers=cap, **warm)
        goal["registers " + ("uncapped" if cap == 0 else f"capped at {cap}")] = r["rate"]
        say(f"step kernel registers {'uncapped' if cap == 0 else f'capped at {cap}'}, {name} "
            f"flowing, A = 0.8: {r['rate']:.3e} grain-steps/s")  # fmt: skip
    # The goal: 1e9 grain-steps/s on the paper's H = 300 bed, flowing, A = 0.8.
    best, row = max(goal, key=goal.get), goal["the table's row"]
    say(f"goal, {name} flowing, A = 0.8, against 1e9 grain-steps/s: {goal[best]:.3e} at best "
        f"({best}), {goal[best] / 1e9:.2f} of it: {'met' if goal[best] >= 1e9 else 'not met'}; "
        f"the table's row {row / 1e9:.2f}")  # fmt: skip
    if not a.no_job:
        import tempfile

        out = a.job_dir or Path(tempfile.mkdtemp(prefix="chuteflow-job-")) / "run"
        ok = job(a.tiny, out) and ok
    say(f"gpu_check: {time.perf_counter() - t_start:.0f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
