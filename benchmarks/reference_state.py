"""A reference of the engine's and samplers' results, to show that a refactor changes nothing.

    python benchmarks/reference_state.py save OUT.npz      # in each checkout (PYTHONPATH=...)
    python benchmarks/reference_state.py save OUT.npz fixed  # engine.skin_frame = "fixed"
    python benchmarks/reference_state.py compare A.npz B.npz

``save`` runs a 10 x 6 x 8 d chute (seed 3, tilted to 24 deg) at A = 0 and 0.8 on 1 and 2
threads: 900 steps with list rebuilds, a profile sampler (windows of 3) and a contact-lifetime
sampler every 150 steps, each continued from a saved checkpoint. It keeps positions,
velocities, spins, forces, torques, the last profile window (phi, vx, sxz, szz, T,
coordination), the lifetimes' open contact keys, the step and the rebuild count: 36 arrays.
``compare`` lists the arrays that differ bit for bit (exit 1 if any). Use one numba cache per
checkout (NUMBA_CACHE_DIR): a profile stress was once seen to differ in its last bit between a
stale cache and a fresh compile of the same code.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numba
import numpy as np


def save(path: str, skin_frame: str | None = None) -> None:
    from chuteflow import Simulation, preset
    from chuteflow.measure import ContactLifetimes, ProfileSampler
    from chuteflow.setup import build_chute, tilt

    out: dict[str, np.ndarray] = {}
    for A in (0.0, 0.8):
        engine = {} if skin_frame is None else {"skin_frame": skin_frame}  # (none before it)
        cfg = preset("quick", geometry={"Lx": 10.0, "Ly": 6.0, "H": 8.0}, contact={"A": A},
                     run={"seed": 3, "settle_max_time": 2.0}, engine=engine)  # fmt: skip
        sim, _ = build_chute(cfg)
        tilt(sim, 24.0)
        with tempfile.TemporaryDirectory() as tmp:
            ck = Path(tmp) / "start.npz"
            sim.save(ck)
            for th in (1, 2):
                numba.set_num_threads(th)
                s, _ = Simulation.load(ck)
                prof = ProfileSampler(zmax=12.0, dz=1.0, window=3)
                lt = ContactLifetimes(2.0, 6.0, 0.01)
                for _ in range(6):
                    s.run(150, threads=th)
                    prof.sample(s)
                    lt.sample(s)
                tag = f"A{A}_t{th}"
                for name in ("positions", "velocities", "angular_velocities", "forces",
                             "torques"):  # fmt: skip
                    out[f"{tag}_{name}"] = getattr(s, name)
                w = prof.windows[-1]
                out[f"{tag}_prof"] = np.column_stack(
                    [w[c] for c in ("phi", "vx", "sxz", "szz", "T", "coordination")])
                out[f"{tag}_lt_keys"] = lt.keys
                out[f"{tag}_step"] = np.int64(s.step)
                out[f"{tag}_reb"] = np.int64(s.n_rebuilds)
    np.savez(path, **out)
    print(f"{path}: {len(out)} arrays")


def compare(a_path: str, b_path: str) -> int:
    a, b = np.load(a_path), np.load(b_path)
    keys = sorted(set(a.files) | set(b.files))
    bad = [k for k in keys if k not in a.files or k not in b.files
           or a[k].shape != b[k].shape or not np.array_equal(a[k], b[k])]  # fmt: skip
    for k in bad:
        print(f"differs: {k}")
    print(f"{len(keys) - len(bad)} of {len(keys)} arrays bit-identical")
    return 1 if bad else 0


if __name__ == "__main__":
    if len(sys.argv) in (3, 4) and sys.argv[1] == "save":
        save(*sys.argv[2:])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    else:
        sys.exit(__doc__)
