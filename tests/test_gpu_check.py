"""The device check runs as it is: its wheel installation, preamble, warm-up, parity and every
table row, under numba's CUDA simulator with the wheels of this machine's Python and, beside
them, only the packages the GPU machine's image has (benchmarks/gpu-image.txt)."""

import importlib.metadata as md
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _image_python(tmp_path: Path) -> tuple[Path, Path]:
    """A Python that sees the standard library and, of this environment's packages, only those
    of the GPU image: this interpreter run with -S (no site-packages), and a folder of links to
    those packages' files for PYTHONPATH. Returns (the interpreter's wrapper, the folder)."""
    farm = tmp_path / "image-site"
    farm.mkdir()
    lines = (ROOT / "benchmarks" / "gpu-image.txt").read_text().splitlines()
    for name in (n.strip() for n in lines if n.strip() and not n.startswith("#")):
        try:
            dist = md.distribution(name)
        except md.PackageNotFoundError:
            continue
        for top in {f.parts[0] for f in dist.files or [] if f.parts[0] != ".."}:
            src = Path(dist.locate_file(top))
            if src.exists() and not (farm / top).exists():
                (farm / top).symlink_to(src)
    wrapper = tmp_path / "python3"
    wrapper.write_text(f'#!/bin/sh\nexec "{sys.executable}" -S "$@"\n')
    wrapper.chmod(0o755)
    return wrapper, farm


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    python, farm = _image_python(tmp_path)
    env.update(PYTHON=str(python), PYTHONPATH=str(farm), CHUTEFLOW_SITE=str(tmp_path / "site"),
               NUMBA_ENABLE_CUDASIM="1", **extra)  # fmt: skip
    return env


def test_the_image_python_lacks_what_the_wheels_bring(tmp_path):
    env = _env(tmp_path)
    code = "import numpy, numba, scipy, tqdm\nimport pydantic"
    res = subprocess.run([env["PYTHON"], "-c", code], env=env, capture_output=True, text=True)
    assert res.returncode == 1 and "No module named 'pydantic'" in res.stderr, res.stderr


def test_gpu_check_refuses_to_start_without_its_wheels(tmp_path):
    (tmp_path / "empty").mkdir()
    env = _env(tmp_path, CHUTEFLOW_WHEELS=str(tmp_path / "empty"))
    res = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_check.sh"), "--tiny"], env=env,
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert res.returncode == 3
    assert "holds no wheels" in res.stderr and "gpu_wheels.sh" in res.stderr


@pytest.mark.slow
def test_gpu_check_runs_every_path_under_the_simulator(tmp_path):
    wheels = tmp_path / "whl"
    env = _env(tmp_path, CHUTEFLOW_WHEELS=str(wheels))
    # pip fetches with this environment's Python; the check runs on the image's alone
    got = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_wheels.sh"), "--here"],
                         env=dict(env, PYTHON=sys.executable),
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    if got.returncode != 0:
        pytest.skip(f"the wheels could not be fetched (no index reachable?): {got.stderr[-500:]}")
    assert any(p.name.startswith("pydantic_core-") for p in wheels.iterdir())
    res = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_check.sh"), "--tiny",
                          "--save-beds", str(tmp_path / "beds")], env=env, capture_output=True,
                         text=True, timeout=900)  # fmt: skip
    out = res.stdout
    assert res.returncode == 0, out[-3000:] + res.stderr[-3000:]
    # pydantic came from the installed wheels, chuteflow from the checkout's src/
    assert f"pydantic from {tmp_path / 'site' / 'pydantic'}" in out
    assert f"chuteflow from {ROOT / 'src' / 'chuteflow'}" in out
    assert "trivial kernel: ok" in out and "device rebuilds" in out
    assert "parity" in out and "(ok:" in out
    rows = [line.split() for line in out.splitlines() if line.startswith("  tiny")]
    assert [(r[2], r[3]) for r in rows] == [("settled", "0.0"), ("settled", "0.8"),
                                            ("flowing", "0.0"), ("flowing", "0.8")]
    assert all(float(r[-1]) > 0 and float(r[-2]) > 0 for r in rows)
    # step kernels launched per step done, reads of the device per 1 000 steps, the share of
    # the time spent waiting for the device
    assert all(1.0 <= float(r[-5]) < 2.0 and 0 < float(r[-6]) <= 1000 for r in rows)
    assert all(0.0 <= float(r[-4]) <= 1.0 for r in rows)
    assert "skin 0.10 d" in out and "skin 0.20 d" in out
    assert "step kernel registers uncapped" in out and "registers capped at 64" in out
    assert "phases, tiny flowing, A = 0.8: a step" in out and "us to queue" in out
    # the goal, read against the best setting (the simulator's rate is far below it)
    goal = [ln for ln in out.splitlines() if ln.startswith("goal, tiny flowing, A = 0.8")]
    assert len(goal) == 1 and "against 1e9 grain-steps/s" in goal[0], out[-2000:]
    assert ": not met; the table's row 0.00" in goal[0], goal
    # chuteflow run --device cuda to its analysis, every flow step on the device
    job = [ln for ln in out.splitlines() if ln.startswith("job: chuteflow run --device cuda")]
    assert len(job) == 1 and "then 20 steps of flow (20 steps on the device" in job[0], out[-2000:]
    assert ": ok (" in job[0] and "FAILED" not in out
    assert "(segments.csv: numba's CUDA simulator, " in job[0], job[0]
    assert (tmp_path / "beds" / "bed_tiny.npz").exists()
    # The command line in the same set-up (the wheels installed above).
    res = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_check.sh"), "--chuteflow",
                          "config", "--set", "contact.A=0.5"], env=env, capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0 and "A = 0.5" in res.stdout, res.stdout[-2000:] + res.stderr
    # A second check starts from the saved bed (the job left out: it ran above).
    path = os.pathsep.join([str(ROOT / "src"), str(tmp_path / "site"), env["PYTHONPATH"]])
    res = subprocess.run([env["PYTHON"], str(ROOT / "benchmarks" / "gpu_check.py"), "--tiny",
                          "--beds", str(tmp_path / "beds"), "--no-job"],
                         env=dict(env, PYTHONPATH=path), capture_output=True, text=True,
                         timeout=900)  # fmt: skip
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "from " + str(tmp_path / "beds" / "bed_tiny.npz") in res.stdout
    assert "job:" not in res.stdout
