"""Helpers shared by the tests of runs (and the synthetic KE series of the judges)."""

import math

import numpy as np
import pytest

from chuteflow import preset
from chuteflow.engine import Simulation
from chuteflow.runner import run_job

STATE = ("positions", "velocities", "angular_velocities", "forces", "torques")


def whole_and_resumed(cfg, tmp_path, stop_after):
    """The run of ``cfg`` in one go, and the same run interrupted after ``stop_after`` flow
    steps and resumed: their directories."""
    whole = run_job(cfg, tmp_path / "whole", progress=False)
    with pytest.raises(KeyboardInterrupt):
        run_job(cfg, tmp_path / "cut", progress=False, stop_after=stop_after)
    return whole, run_job(cfg, tmp_path / "cut", resume=True, progress=False)


def assert_same_final_state(a_dir, b_dir):
    a, _ = Simulation.load(a_dir / "final.npz")
    b, _ = Simulation.load(b_dir / "final.npz")
    assert a.step == b.step
    for name in STATE:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def tiny(**over):
    """A 5 x 5 x 4 d chute with A = 0.05 for 3000 steps at 24 deg: ``over`` updates the
    sections (``run={"steps": 2000}``)."""
    base = {
        "contact": {"A": 0.05},
        "geometry": {"Lx": 5.0, "Ly": 5.0, "H": 4.0},
        "run": {"theta": 24.0, "steps": 3000, "settle_max_time": 1.0, "seed": 7, "until": "steps"},
        "output": {"thermo_every": 500, "checkpoint_every": 1000, "dump_every": 1500,
                   "profile_window": 4},
        "engine": {},
    }
    for k, v in over.items():
        base[k].update(v)
    return preset("quick", **base)


def ke_series(ke, t_end=250.0, noise=0.02, seed=3, corr=2.0):
    """A KE series sampled every 0.1 tau with AR(1) noise (correlation time ``corr`` tau,
    relative amplitude ``noise``), as a chute's thermo.csv has it."""
    t = np.arange(0.0, t_end + 1e-9, 0.1)
    rng = np.random.default_rng(seed)
    a = math.exp(-0.1 / corr)
    x = np.zeros(t.size)
    for i in range(1, t.size):
        x[i] = a * x[i - 1] + math.sqrt(1 - a * a) * rng.normal()
    true = ke(t)
    return t, true * (1 + noise * x), true
