"""Every CUDA kernel compiles for a real GPU (sm_90) with numba-cuda's own compiler, here, with
no GPU: the simulator runs kernels as Python and cannot tell (benchmarks/gpu_compile.py)."""

import os
import site
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_every_kernel_compiles_for_a_real_gpu(tmp_path):
    # numba-cuda in a venv of its own: installed beside the suite's numba it would replace the
    # simulator the other tests use. The suite's packages stay visible through a .pth file.
    venv = tmp_path / "v"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    own = subprocess.run([str(py), "-c", "import site; print(site.getsitepackages()[0])"],
                         capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    parents = [p for p in site.getsitepackages() if Path(p).is_dir()]
    Path(own, "suite.pth").write_text(
        "".join(f"import site; site.addsitedir({p!r})\n" for p in parents))
    got = subprocess.run([str(py), "-m", "pip", "install", "-q", "numba-cuda[cu12]>=0.30"],
                         capture_output=True, text=True, timeout=900)  # fmt: skip
    if got.returncode != 0:
        pytest.skip(f"numba-cuda could not be installed (no index reachable?): "
                    f"{got.stderr[-500:]}")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NUMBA_ENABLE_CUDASIM")}
    res = subprocess.run([str(py), str(ROOT / "benchmarks" / "gpu_compile.py")], env=env,
                         capture_output=True, text=True, timeout=1500, cwd=ROOT)  # fmt: skip
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-4000:]
    assert "_step " in out and "FAILED" not in out, out[-4000:]
    # The last two columns: static shared memory [B] (SCAN_BLOCK int64, (6, THREADS) float64
    # in the two kernels that have any) and the block as the GPU launches it (the prefix sum's
    # is 1 024 there, 256 under the simulator that recorded it).
    rows = {ln.split()[0]: ln.split() for ln in out.splitlines() if ln.startswith("_")}
    assert rows["_block_scan"][-2:] == ["8192", "1024"], out[-4000:]
    assert rows["_bounds"][-2:] == ["6144", "128"] and rows["_step"][-2:] == ["0", "128"]


def test_a_block_fits_an_sm_only_within_its_registers():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import gpu_compile

    # 65 536 registers an SM, allocated per warp in 256s; 2 048 threads an SM
    assert gpu_compile.occupancy(64, 1024) == 0.5
    assert gpu_compile.occupancy(65, 1024) == 0.0  # this block would not launch
    assert gpu_compile.occupancy(118, 128) == 0.25  # the step kernel: 4 blocks an SM
    ptx = ".visible .shared .align 8 .b8 _cudapy_smem_1[8192];\n.shared .align 4 .f32 s2[10];\n"
    assert gpu_compile.static_shared(ptx) == 8192 + 40
