"""The CUDA backend against the CPU one, under numba's CUDA simulator (no GPU needed).

Run in a subprocess with NUMBA_ENABLE_CUDASIM=1 so the rest of the suite keeps the real
numba.cuda (the simulator must be chosen before numba.cuda is first imported)."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

SCRIPT = textwrap.dedent(
    """
    import numpy as np
    from chuteflow import Simulation
    from chuteflow.model import pair_force, pair_force_cpu
    from chuteflow.engine import cuda as gpu
    from numba import cuda

    # 1. The device contact law equals the CPU one, input for input.
    rng = np.random.default_rng(0)
    @cuda.jit
    def k(inp, out):
        i = cuda.grid(1)
        if i < inp.shape[0]:
            a = inp[i]
            r = gpu.pair_force_gpu(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9],
                                   a[10], a[11], a[12], 2e5, 2e5 * 2 / 7, 50.0, 0.0, 0.5, a[13],
                                   0.01, 0.04, 1e-4, 1.0)
            for m in range(9):
                out[i, m] = r[m]
    n = 64
    inp = np.zeros((n, 14))
    d = rng.normal(size=(n, 3)); d /= np.linalg.norm(d, axis=1)[:, None]
    inp[:, :3] = d * rng.uniform(0.995, 1.045, n)[:, None]
    inp[:, 3:9] = rng.normal(size=(n, 6))
    inp[:, 9:12] = rng.normal(scale=1e-4, size=(n, 3))
    inp[:, 12] = 0.5
    inp[:, 13] = rng.choice([0.0, 0.5], n)
    out = np.zeros((n, 9))
    k[1, 64](inp, out)
    ref = np.array([pair_force_cpu(*a[:13], 2e5, 2e5 * 2 / 7, 50.0, 0.0, 0.5, a[13], 0.01,
                                   0.04, 1e-4, 1.0) for a in inp])
    assert np.allclose(out, ref, rtol=1e-13, atol=1e-15), np.abs(out - ref).max()
    assert np.count_nonzero(ref[:, 0]) > 10

    # 2. A small bed on a frozen base: CPU and GPU runs agree to round-off, rebuilds included.
    g = np.stack(np.meshgrid(np.arange(4), np.arange(4), np.arange(3), indexing="ij"), -1)
    g = g.reshape(-1, 3)
    x = 0.5 + 1.02 * g + rng.uniform(-0.01, 0.01, g.shape) + [0, 0, 1.0]
    base = np.stack(np.meshgrid(np.arange(4), np.arange(4), indexing="ij"), -1).reshape(-1, 2)
    xb = np.column_stack([base * 1.02 + 0.5, np.zeros(len(base))])
    X = np.vstack([xb, x])
    fr = np.arange(len(X)) < len(xb)
    V = np.zeros_like(X); V[~fr] = rng.normal(0, 0.3, (int((~fr).sum()), 3))
    kw = dict(frozen=fr, box=(4.08, 4.08), gravity=(0.4, 0.0, -0.9), A=0.3, skin=0.02)
    cpu_sim = Simulation.from_grains(X, V, **kw).run(300)
    gpu_sim = Simulation.from_grains(X, V, device="cuda", **kw).run(120).run(180)
    assert gpu_sim.n_rebuilds > 1
    # The device rebuilt the list itself: the renumbering, rows and histories are the CPU's.
    assert gpu_sim.n_rebuilds == cpu_sim.n_rebuilds
    for key in ("tag", "image", "frozen"):
        assert np.array_equal(getattr(cpu_sim.grains, key), getattr(gpu_sim.grains, key)), key
    for key in ("row_start", "nbr"):
        assert np.array_equal(getattr(cpu_sim.pairs, key), getattr(gpu_sim.pairs, key)), key
    assert np.allclose(cpu_sim.pairs.hist, gpu_sim.pairs.hist, rtol=1e-9, atol=1e-13)
    # The skin test's frame (engine.skin), made on the device from its layers of cells, and
    # the runs' steps since the last rebuild (a run cut into calls there) are the CPU's.
    assert cpu_sim.pairs.frame[0] > 0 and cpu_sim.ref_step == gpu_sim.ref_step
    assert np.allclose(cpu_sim.pairs.frame, gpu_sim.pairs.frame, rtol=1e-9, atol=1e-12)
    assert np.allclose(cpu_sim.grains.u_ref, gpu_sim.grains.u_ref, rtol=1e-9, atol=1e-12)
    assert np.count_nonzero(np.abs(gpu_sim.pairs.hist).sum(1)) > 0  # open contacts carried
    # The CPU pass's flags come back with the histories (a CPU run may take over).
    assert np.all(gpu_sim.pairs.touch >= (gpu_sim.pairs.hist != 0).any(1))
    for name in ("positions", "velocities", "angular_velocities", "forces", "torques"):
        a, b = getattr(cpu_sim, name), getattr(gpu_sim, name)
        assert np.allclose(a, b, rtol=1e-9, atol=1e-11), (name, np.abs(a - b).max())
    # Without cohesion a pair leaves contact straight out of range: its displacement must be
    # zeroed then, in both planes of the double buffer.
    kw0 = dict(kw, A=0.0)
    cpu0 = Simulation.from_grains(X, V, **kw0).run(150)
    gpu0 = Simulation.from_grains(X, V, device="cuda", **kw0).run(150)
    assert cpu0.n_rebuilds == gpu0.n_rebuilds
    assert np.array_equal(cpu0.pairs.nbr, gpu0.pairs.nbr)
    assert np.allclose(cpu0.pairs.hist, gpu0.pairs.hist, rtol=1e-9, atol=1e-13)
    assert np.allclose(cpu0.velocities, gpu0.velocities, rtol=1e-9, atol=1e-11)
    # Buffers too small for a rebuild. Pairs: the rows are filled again into larger buffers
    # before any step runs, the CPU's list. Cells: a coarser grid, a correct list numbered
    # otherwise (positions and velocities come back in the grains' first order, so they still
    # compare directly). Both grow for the next rebuild.
    from chuteflow.engine.neighbor import cell_grid
    ref = Simulation.from_grains(X, V, **kw).run(100)  # a rebuild at step 86
    small_pairs = Simulation.from_grains(X, V, device="cuda", **kw).run(1)
    lst = small_pairs.backend.list
    lst.cap_pairs = 1
    lst.pool.bufs.clear()  # (no larger buffer to fall back on)
    small_pairs.run(99)
    assert lst.cap_pairs > 1 and small_pairs.n_rebuilds == ref.n_rebuilds > 1
    assert np.array_equal(ref.pairs.nbr, small_pairs.pairs.nbr)
    assert np.allclose(ref.pairs.hist, small_pairs.pairs.hist, rtol=1e-9, atol=1e-13)
    assert np.allclose(ref.positions, small_pairs.positions, rtol=1e-9, atol=1e-11)
    small_cells = Simulation.from_grains(X, V, device="cuda", **kw).run(1)
    lst = small_cells.backend.list
    ncell = cell_grid(ref.box, ref.periodic, ref.list_range, X)[2]
    assert ncell[2] > 2
    lst.cap_cells = int(ncell[0] * ncell[1]) + 1  # room for one layer of cells only
    lst.pool.bufs.clear()
    small_cells.run(99)
    assert lst.cap_cells > ncell[0] * ncell[1] + 1 and small_cells.n_rebuilds == ref.n_rebuilds > 1
    assert not np.array_equal(ref.grains.tag, small_cells.grains.tag)  # numbered otherwise
    for name in ("positions", "velocities", "angular_velocities"):
        a, b = getattr(ref, name), getattr(small_cells, name)
        assert np.allclose(a, b, rtol=1e-9, atol=1e-11), (name, np.abs(a - b).max())
    # The state stays on the device between run() calls; a host change is uploaded again.
    gpu_sim.set_gravity((0.0, 0.0, -1.0)); cpu_sim.set_gravity((0.0, 0.0, -1.0))
    gpu_sim.run(50); cpu_sim.run(50)
    assert np.allclose(cpu_sim.positions, gpu_sim.positions, rtol=1e-9, atol=1e-11)
    # 3. The profile sampler on the device: the CPU's sums, and no copy of the state.
    from chuteflow.measure import ProfileSampler
    pc, pg = ProfileSampler(12.0, 1.0, 2), ProfileSampler(12.0, 1.0, 2)
    for _ in range(2):
        cpu_sim.run(10); gpu_sim.run(10)
        pc.sample(cpu_sim); pg.sample(gpu_sim)
        assert gpu_sim.backend.host_stale  # the sampler read nothing from the host
    for key, a in pc.windows[0].items():
        b = pg.windows[0][key]
        assert np.allclose(a, b, rtol=1e-9, atol=1e-9, equal_nan=True), (key, a, b)
    assert pc.windows[0]["szz"].max() > 0.1
    # The contact-lifetime sampler finds the same contacts on the device.
    from chuteflow.measure import ContactLifetimes
    lc, lg = ContactLifetimes(0.0, 6.0, 1e-3), ContactLifetimes(0.0, 6.0, 1e-3)
    for _ in range(4):
        cpu_sim.run(10); gpu_sim.run(10)
        lc.sample(cpu_sim); lg.sample(gpu_sim)
    assert gpu_sim.backend.host_stale
    assert lc.keys.size > 3 and np.array_equal(lc.keys, lg.keys)
    assert np.array_equal(lc.first, lg.first)
    assert np.allclose(lc.zfirst, lg.zfirst, rtol=0, atol=1e-9)  # the midpoints' heights
    assert np.allclose(lc.nlast, lg.nlast, rtol=0, atol=1e-9)  # and the normals
    assert np.allclose(lc.nfirst, lg.nfirst, rtol=0, atol=1e-9)
    assert np.all((lc.zfirst >= 0.0) & (lc.zfirst <= 6.0))

    # 4. The device prefix sum over several blocks (and a scan of the block sums).
    a = rng.integers(0, 5, 3 * gpu.SCAN_BLOCK + 17).astype(np.int64)
    da = cuda.to_device(a)
    gpu.inclusive_scan(da, a.shape[0])
    assert np.array_equal(da.copy_to_host(), np.cumsum(a))
    # 5. Between rebuilds the host waits on the device once per batch of steps, not per step:
    # count every copy back (the simulator's arrays) over a run with rebuilds in it.
    from numba.cuda.simulator.cudadrv.devicearray import FakeCUDAArray
    copies = []
    plain = FakeCUDAArray.copy_to_host
    def counted(self, *a, **k):
        copies.append(1)
        return plain(self, *a, **k)
    FakeCUDAArray.copy_to_host = counted
    eng = gpu_sim.backend
    eng.batch = 16
    gpu_sim.set_gravity((0.4, 0.0, -0.9))
    gpu_sim.run(1)  # the upload after the host change, outside the count
    copies.clear()
    r0, a0 = gpu_sim.n_rebuilds, eng.list.pool.allocations
    reads0, launched0 = eng.reads, eng.launched
    gpu_sim.run(160)
    FakeCUDAArray.copy_to_host = plain
    reb = gpu_sim.n_rebuilds - r0
    assert reb >= 1, "no rebuild fell inside the counted run"
    # and the rebuilds reused the buffers of the ones before (the system did not grow)
    assert eng.list.pool.allocations == a0, (eng.list.pool.allocations, a0)
    # every copy back is a read of the status (one per batch): a rebuild reads nothing
    reads = eng.reads - reads0
    assert len(copies) == reads, (len(copies), reads, reb)
    # one read per batch of 16, one at the start and one at the end, and at most one more per
    # rebuild
    assert reads <= 160 // 16 + 2 + reb, (reads, reb)
    # no step launched for nothing while rebuilds are more than a batch apart
    assert eng.launched - launched0 <= 160 + 16 * reb
    cpu_sim.set_gravity((0.4, 0.0, -0.9)); cpu_sim.run(161)
    assert cpu_sim.n_rebuilds - gpu_sim.n_rebuilds == 0
    assert np.allclose(cpu_sim.positions, gpu_sim.positions, rtol=1e-9, atol=1e-11)
    print("OK", gpu_sim.n_rebuilds, reb, len(copies))
    """
)


@pytest.mark.slow
def test_cuda_kernels_match_cpu_under_the_simulator():
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    res = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True,
                         timeout=900)  # fmt: skip
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "OK" in res.stdout


def _batches(intervals, most: int = 64) -> tuple[float, float]:
    """Step kernels launched and reads of the device per step done, for rebuilds due after
    each of ``intervals`` steps in turn, batches chosen by ``next_batch`` as ``advance`` does."""
    from chuteflow.engine.cuda import next_batch

    launched = reads = done = since = last = 0
    for due in intervals:
        while True:
            b = next_batch(most, last, since)
            launched += b
            reads += 1
            if since + b >= due:  # the batch reached the drift that makes the rebuild due
                done += due - since
                last, since = due, 0
                break
            since += b
            done += b
    return launched / done, reads / done


def test_batches_end_where_the_next_rebuild_is_due():
    # Rebuilds far apart: one read per 64 steps, a batch's tail after a rebuild the only loss.
    launched, reads = _batches([640] * 20)
    assert launched == pytest.approx(1.0) and reads == pytest.approx(1 / 64)
    # Every 17 steps (a fast flow): whole batches of 64 would launch 64 kernels per 17 steps;
    # batches that end at the expected rebuild launch none for nothing, one read per rebuild.
    launched, reads = _batches([17] * 50)
    assert launched < 1.0 + 64 / (17 * 50) and reads < 1 / 17 + 2 / (17 * 50)
    # Irregular intervals: few steps launched for nothing, reads a few per rebuild.
    rng = np.random.default_rng(0)
    launched, reads = _batches(list(rng.integers(15, 20, 200)))
    assert launched < 1.25 and reads < 3 / 15
    # After short intervals a long stretch without a rebuild: the batch grows back to 64.
    from chuteflow.engine.cuda import next_batch

    sizes, since = [], 0
    while since < 1000:
        sizes.append(next_batch(64, 10, since))
        since += sizes[-1]
    assert sizes[0] == 10 and sizes[-1] == 64 and len(sizes) < 1000 / 64 + 8


JOB = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    import numpy as np
    sys.path.insert(0, sys.argv[2])
    from helpers import tiny
    from chuteflow import Simulation
    from chuteflow.engine import cuda as gpu
    from chuteflow.runner import run_job

    out = Path(sys.argv[1])
    on_device = []  # the steps each CudaBackend.advance was asked for
    plain = gpu.CudaBackend.advance
    def counted(self, steps):
        on_device.append(steps)
        return plain(self, steps)
    gpu.CudaBackend.advance = counted
    every = {"thermo_every": 5, "sample_every": 5, "profile_window": 2, "checkpoint_every": 10,
             "dump_every": 10, "lifetime_every": 2, "lifetime_time": 0.001}
    run_job(tiny(run={"steps": 100, "settle_max_time": 0.3}, output=every), out / "parent",
            progress=False, analyze=False)
    assert not on_device  # the parent ran on the CPU
    def child(device, steps=20):
        return tiny(run={"steps": steps, "start_from": str(out / "parent")}, output=every,
                    engine={"device": device})
    def same(a, b, what):
        for key in ("positions", "velocities", "angular_velocities"):
            x, y = getattr(a, key), getattr(b, key)
            assert np.allclose(x, y, rtol=1e-9, atol=1e-11), (what, key, np.abs(x - y).max())
    cpu = run_job(child("cpu"), out / "cpu", progress=False, analyze=False)
    ref, _ = Simulation.load(cpu / "final.npz")
    # 1. A CPU run's final state continued on the device (run.start_from): every step there,
    # every sampler and writer on the device's state.
    dev = run_job(child("cuda"), out / "cuda", progress=False)
    assert sum(on_device) == 20, on_device
    sim, _ = Simulation.load(dev / "final.npz", device="cpu")
    assert sim.step == ref.step and type(sim.backend).__name__ == "CpuBackend"
    same(ref, sim, "cuda")
    t_cpu = np.loadtxt(cpu / "thermo.csv", delimiter=",", skiprows=1, usecols=(3, 4))
    t_dev = np.loadtxt(dev / "thermo.csv", delimiter=",", skiprows=1, usecols=(3, 4))
    assert t_cpu.shape == t_dev.shape and np.allclose(t_cpu, t_dev, rtol=1e-9)
    for f in ("profiles.csv", "contact_lifetimes.csv", "contact_clusters.csv"):
        a = np.genfromtxt(cpu / f, delimiter=",", skip_header=1)
        b = np.genfromtxt(dev / f, delimiter=",", skip_header=1)
        assert a.shape == b.shape and a.size and np.allclose(a, b, rtol=1e-7, atol=1e-9,
                                                             equal_nan=True), f
    assert (dev / "analysis" / "summary.json").exists()
    # 2. Interrupted on the CPU, resumed on the device.
    on_device.clear()
    try:
        run_job(child("cpu"), out / "to_cuda", progress=False, stop_after=10, analyze=False)
    except KeyboardInterrupt:
        pass
    assert not on_device
    run_job(child("cuda"), out / "to_cuda", resume=True, progress=False, analyze=False)
    assert sum(on_device) == 10, on_device
    sim, _ = Simulation.load(out / "to_cuda" / "final.npz", device="cpu")
    same(ref, sim, "to_cuda")
    # 3. The device's run extended on the CPU (resume with a larger run.steps).
    on_device.clear()
    run_job(child("cpu", 30), dev, resume=True, progress=False, analyze=False)
    assert not on_device
    ref30, _ = Simulation.load(run_job(child("cpu", 30), out / "cpu30", progress=False,
                                       analyze=False) / "final.npz")
    sim, _ = Simulation.load(dev / "final.npz")
    assert sim.engine.device == "cpu" and sim.step == ref30.step
    same(ref30, sim, "extended on the CPU")
    # What ran where, segment by segment (config.toml keeps the first segment's engine).
    from chuteflow.io import read_segments
    def where(run):
        return [(r["how"], r["device"], r["processor"]) for r in read_segments(run)]
    sim_name = "numba's CUDA simulator"
    assert [w[:2] for w in where(out / "to_cuda")] == [("start_from", "cpu"), ("resume", "cuda")]
    assert where(dev)[0] == ("start_from", "cuda", sim_name) and where(dev)[1][:2] == (
        "extend", "cpu"), where(dev)
    print("OK", len(t_dev))
    """
)


@pytest.mark.slow
def test_a_run_moves_between_the_cpu_and_the_device_under_the_simulator(tmp_path):
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
    tests = os.path.dirname(os.path.abspath(__file__))
    res = subprocess.run([sys.executable, "-c", JOB, str(tmp_path), tests], env=env,
                         capture_output=True, text=True, timeout=900)  # fmt: skip
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "OK" in res.stdout
