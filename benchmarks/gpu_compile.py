"""Every CUDA kernel of chuteflow compiled for a real GPU, here, with no GPU: the check that
numba's CUDA simulator cannot make (it runs the kernels as Python, so a construct that numba's
CUDA compiler refuses passes there), with each kernel's registers and spills on the target.

    pip install 'numba-cuda[cu12]' pytest -e .     # numba-cuda with NVVM and ptxas, no driver
    python benchmarks/gpu_compile.py [--cc 9.0]   # H100 / H200: compute capability 9.0

1. A child process runs ``gpu_check.py --tiny`` and a few steps that launch what it does not
   (the contact-lifetime sampler, the prefix sum's upper levels) under the simulator
   (``NUMBA_ENABLE_CUDASIM=1``) and records the numba types of the arguments of every launch
   of a kernel of chuteflow or of the check.
2. This process compiles each kernel once per signature seen, with numba-cuda's own compiler
   (``cuda.compile_ptx``: type inference, lowering, NVVM; no device is needed), and, where
   ``ptxas`` is there (the pip wheel nvidia-cuda-nvcc-cu12 has it), assembles the PTX for
   ``sm_XX`` and reads its resources: registers per thread, spill stores and loads [bytes],
   the stack frame [bytes]; from the PTX itself, its static shared memory [bytes] and
   ``calls``, the device functions NVVM left as calls.
3. A kernel whose block, as the runs launched it (the prefix sum's at the GPU's
   ``SCAN_BLOCK``), would not launch on the GPU fails: over 1 024 threads, more registers than
   an SM's 65 536, or over 48 KiB of static shared memory. The simulator launches any block.

A kernel of ``chuteflow.engine.cuda`` that neither run launches is named as not covered. Exit
1 if a kernel fails to compile, would not launch or is not covered.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import pickle
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
KERNELS = "chuteflow.engine.cuda"  # the module whose kernels must all be launched
SMEM_STATIC = 48 * 1024  # static shared memory a block may have [bytes]


def record(out: Path) -> int:
    """Run ``gpu_check.py --tiny`` and ``cover()`` under the simulator; pickle
    {(module, name): {signature}} of the kernels launched."""
    import numba
    from numba.cuda.simulator.kernel import FakeCUDAKernel

    seen: dict[tuple[str, str], set[tuple]] = {}
    blocks: dict[tuple[str, str], int] = {}  # the most threads a block of each kernel had

    class Launch:
        def __init__(self, kernel: FakeCUDAKernel, threads: int) -> None:
            self.kernel, self.threads = kernel, threads

        def __call__(self, *args: object) -> object:
            fn = self.kernel.py_func
            key = (fn.__module__, fn.__qualname__)
            seen.setdefault(key, set()).add(tuple(numba.typeof(a) for a in args))
            blocks[key] = max(blocks.get(key, 0), self.threads)
            return self.kernel(*args)

    def launch(kernel: FakeCUDAKernel, conf: tuple) -> Launch:
        block = conf[1] if isinstance(conf[1], tuple) else (conf[1],)
        return Launch(configure(kernel, conf), math.prod(int(b) for b in block))

    configure = FakeCUDAKernel.__getitem__
    FakeCUDAKernel.__getitem__ = launch
    sys.path.insert(0, str(HERE))
    import gpu_check

    sys.argv = ["gpu_check.py", "--tiny"]
    rc = gpu_check.main()
    if rc == 0:
        cover()
    seen = {k: v for k, v in seen.items() if k[0].split(".")[0] in ("chuteflow", "gpu_check")}
    # The prefix sum's blocks are smaller under the simulator (engine.cuda.SCAN_BLOCK).
    scan_block = importlib.import_module(KERNELS).SCAN_BLOCK
    out.write_bytes(pickle.dumps({"seen": seen, "blocks": blocks, "scan_block": scan_block,
                                  "defined": kernels_of(KERNELS), "rc": rc}))  # fmt: skip
    return 0


def cover() -> None:
    """Launch what ``gpu_check.py --tiny`` does not: the contact-lifetime sampler's kernels and
    the prefix sum's upper levels. A launch's types, not its sizes, make its signature, so a few
    steps of a small bed do."""
    import gpu_check
    import numpy as np
    from numba import cuda

    from chuteflow import Simulation
    from chuteflow.engine import cuda as gpu
    from chuteflow.measure import ContactLifetimes

    x, v, frozen, side = gpu_check.small_bed(4)
    sim = Simulation.from_grains(x, v, frozen=frozen, box=(side, side), gravity=(0.4, 0.0, -0.9),
                                 A=0.3, device="cuda")  # fmt: skip
    lifetimes = ContactLifetimes(0.0, 6.0, 1e-3)
    for _ in range(2):
        sim.run(2)
        lifetimes.sample(sim)
    a = np.arange(3 * gpu.SCAN_BLOCK + 17, dtype=np.int64) % 5
    da = cuda.to_device(a)
    gpu.inclusive_scan(da, a.shape[0])
    if not np.array_equal(da.copy_to_host(), np.cumsum(a)):
        raise SystemExit("gpu_compile: the device prefix sum is wrong")


def kernels_of(module: str) -> list[str]:
    """The functions of ``module`` decorated ``@cuda.jit`` (kernels, not device functions)."""
    import ast
    import importlib.util

    tree = ast.parse(Path(importlib.util.find_spec(module).origin).read_text())
    return sorted(f.name for f in tree.body if isinstance(f, ast.FunctionDef)
                  and any(ast.unparse(d) == "cuda.jit" for d in f.decorator_list))  # fmt: skip


def _ptxas() -> str | None:
    """The ptxas of the nvidia-cuda-nvcc wheel, whose NVVM made the PTX (an older ptxas may not
    read its PTX version), else the one on PATH."""
    try:
        import nvidia.cuda_nvcc as nvcc

        for base in nvcc.__path__:
            p = Path(base) / "bin" / "ptxas"
            if p.exists():
                return str(p)
    except ImportError:
        pass
    return shutil.which("ptxas")


def resources(ptxas: str, ptx: str, cc: tuple[int, int], cap: int = 0) -> dict[str, int]:
    """Registers, spill stores and loads, and stack frame of the PTX's kernel on sm_XX (with
    at most ``cap`` registers a thread where ``cap``)."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "k.ptx"
        src.write_text(ptx)
        cmd = [ptxas, f"-arch=sm_{cc[0]}{cc[1]}", "-v", "-c", str(src), "-o",
               str(Path(tmp) / "k.cubin")] + ([f"-maxrregcount={cap}"] if cap else [])  # fmt: skip
        res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"ptxas: {res.stderr.strip()[-800:]}")
    text = res.stderr + res.stdout
    out = {}
    for key, pat in (("registers", r"Used (\d+) registers"),
                     ("spill_stores", r"(\d+) bytes spill stores"),
                     ("spill_loads", r"(\d+) bytes spill loads"),
                     ("stack", r"(\d+) bytes stack frame")):  # fmt: skip
        vals = [int(v) for v in re.findall(pat, text)]
        out[key] = max(vals) if vals else 0
    return out


def static_shared(ptx: str) -> int:
    """Bytes of the PTX's ``.shared`` arrays: numba declares them at module scope, which
    ``ptxas -c`` leaves out of a kernel's smem."""
    decl = re.findall(r"^\s*(?:\.visible\s+|\.extern\s+)?\.shared\s+(?:\.align\s+\d+\s+)?"
                      r"\.[bsuf](\d+)\s+[\w$]+\[(\d+)\]", ptx, re.M)  # fmt: skip
    return sum(int(bits) // 8 * int(n) for bits, n in decl)


def occupancy(regs: int, threads: int) -> float:
    """Share of an sm_90 SM's 2 048 thread slots that blocks of ``threads`` threads using
    ``regs`` registers each can fill (65 536 registers, allocated per warp in 256s)."""
    per_warp = -(-regs * 32 // 256) * 256
    warps = -(-threads // 32)
    blocks = min(65536 // (per_warp * warps), 2048 // threads, 32)
    return blocks * threads / 2048


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--cc", default="9.0", help="compute capability to compile for (9.0: H100)")
    ap.add_argument("--cap", default="64,80,96",
                    help="register caps to assemble the heavier kernels at (ptxas -maxrregcount)")
    ap.add_argument("--ptx", type=Path, help="write each kernel's PTX here (KERNEL.ptx)")
    ap.add_argument("--record", type=Path, help=argparse.SUPPRESS)  # the child's job
    a = ap.parse_args()
    if a.record is not None:
        return record(a.record)
    if os.environ.get("NUMBA_ENABLE_CUDASIM") == "1":
        print("gpu_compile: unset NUMBA_ENABLE_CUDASIM: the compiler is numba-cuda's own",
              file=sys.stderr)  # fmt: skip
        return 2
    cc = tuple(int(p) for p in a.cc.split("."))
    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "launches.pkl"
        env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1", PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT / "src"),
                                                          env.get("PYTHONPATH")]))  # fmt: skip
        print("gpu_compile: recording the kernel launches of gpu_check.py --tiny and of the "
              "kernels it leaves out ...", flush=True)  # fmt: skip
        run = subprocess.run([sys.executable, __file__, "--record", str(rec)], env=env,
                             capture_output=True, text=True)  # fmt: skip
        if run.returncode != 0 or not rec.exists():
            print(run.stdout[-3000:], run.stderr[-3000:], sep="\n", file=sys.stderr)
            print("gpu_compile: the simulator's run failed", file=sys.stderr)
            return 1
        got = pickle.loads(rec.read_bytes())
    if got["rc"] != 0:
        print(f"gpu_compile: gpu_check.py --tiny returned {got['rc']}", file=sys.stderr)
        return 1
    from types import SimpleNamespace

    sys.path.insert(0, str(ROOT / "src"))  # as the child: this checkout's chuteflow

    from numba import cuda
    from numba.cuda import dispatcher

    # A device function called from a kernel is compiled for the current device's compute
    # capability, which needs a driver; with none, say which device it is.
    dispatcher.get_current_device = lambda: SimpleNamespace(compute_capability=cc)

    gpu = importlib.import_module(KERNELS)  # with no simulator: the GPU's block sizes
    ptxas = _ptxas()
    print(f"gpu_compile: compiling for compute capability {cc[0]}.{cc[1]} "
          f"({'ptxas ' + ptxas if ptxas else 'no ptxas: PTX only'})\n")  # fmt: skip
    print(f"{'kernel':<32} {'sigs':>4} {'PTX kB':>7} {'calls':>5} {'regs':>5} "
          f"{'spill st/ld B':>13} {'stack B':>7} {'smem B':>6} {'block':>5}")  # fmt: skip
    caps = sorted(int(c) for c in a.cap.split(",") if c.strip())
    failed, unfit, tools, heavy = [], [], "", {}
    for (mod, name), sigs in sorted(got["seen"].items()):
        kernel = getattr(importlib.import_module(mod), name)
        py_func, opts = kernel.py_func, getattr(kernel, "targetoptions", {})
        threads = got["blocks"].get((mod, name), 0)
        if threads == got["scan_block"]:
            threads = gpu.SCAN_BLOCK  # the GPU's prefix-sum block
        worst: dict[str, int] = {}
        size = calls = smem = 0
        try:
            for sig in sorted(sigs, key=str):
                ptx, _ = cuda.compile_ptx(py_func, sig, cc=cc,
                                          fastmath=bool(opts.get("fastmath", False)))  # fmt: skip
                size = max(size, len(ptx))
                smem = max(smem, static_shared(ptx))
                # Device functions NVVM did not inline (a call each: the ABI's spills and moves).
                calls = max(calls, len(re.findall(r"^\s*call(?:\.uni)?\b", ptx, re.M)))
                if a.ptx is not None:
                    a.ptx.mkdir(parents=True, exist_ok=True)
                    (a.ptx / f"{name}.ptx").write_text(ptx)
                tools = tools or next((ln.strip("/ ") for ln in ptx.splitlines()
                                       if "compilation tools" in ln), "")  # fmt: skip
                if ptxas:
                    for k, v in resources(ptxas, ptx, cc).items():
                        worst[k] = max(worst.get(k, 0), v)
                    if caps and worst["registers"] > caps[0]:
                        heavy[name] = (worst["registers"], ptx)
        except Exception as err:  # a kernel the compiler refuses: the point of the check
            failed.append(name)
            print(f"{name:<32} FAILED: {type(err).__name__}: {str(err)[:1500]}")
            continue
        res = (f"{worst['registers']:>5} {worst['spill_stores']:>6}/{worst['spill_loads']:<6} "
               f"{worst['stack']:>7}" if worst else f"{'':>29}")  # fmt: skip
        print(f"{name:<32} {len(sigs):>4} {size / 1e3:>7.1f} {calls:>5} {res} {smem:>6} "
              f"{threads:>5}", flush=True)  # fmt: skip
        # What the simulator cannot refuse: a block that does not fit an SM fails at launch.
        why = []
        if threads > 1024 or (worst and occupancy(worst["registers"], threads) == 0):
            why.append(f"{worst.get('registers', '?')} registers x {threads} threads: more "
                       "than 1 024 threads or an SM's 65 536 registers")  # fmt: skip
        if smem > SMEM_STATIC:
            why.append(f"{smem} B of static shared memory: more than {SMEM_STATIC}")
        if why:
            unfit.append(name)
            print(f"{name:<32} FAILED to fit a block: {'; '.join(why)}")
    if heavy:
        threads = gpu.THREADS  # the grain and pair kernels' blocks
        print(f"\nregister caps (ptxas -maxrregcount; occupancy of an SM at {threads} threads a "
              "block, 64 K registers and 2 048 threads an SM):")  # fmt: skip
        for name, (regs, ptx) in heavy.items():
            row = [f"{regs} regs: {occupancy(regs, threads):.0%}"]
            for cap in (c for c in caps if c < regs):
                r = resources(ptxas, ptx, cc, cap)
                occ = occupancy(r["registers"], threads)
                row.append(f"cap {cap}: {r['registers']} regs, spills {r['spill_stores']}/"
                           f"{r['spill_loads']} B, {occ:.0%}")  # fmt: skip
            print(f"  {name:<30} " + "; ".join(row))
    launched = {name for mod, name in got["seen"] if mod == KERNELS}
    missing = [n for n in got["defined"] if n not in launched]
    print(f"\ngpu_compile: {len(got['seen']) - len(failed)} of {len(got['seen'])} kernels "
          f"compiled, {len(unfit)} of them too large a block"
          f"{': ' + ', '.join(unfit) if unfit else ''}; {len(missing)} of {KERNELS}'s "
          f"{len(got['defined'])} not launched by the "
          f"simulator's runs{': ' + ', '.join(missing) if missing else ''}; NVVM: "
          f"{tools or 'none ran'}")  # fmt: skip
    return 1 if failed or unfit or missing else 0


if __name__ == "__main__":
    sys.exit(main())
