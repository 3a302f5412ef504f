"""Would a longer window make a wandering bed settle? On each run given, the KE change over the
last k average_time (k = 1 .. 8) at the end of its flow, with its error, and the first time at
which a judge trying those lengths would have found |change| + 2 err <= tol: over the span
itself, and as a rate per average_time (the span's change / k).

    python reports/regime/windows.py RUN_DIR ...   (bash reports/regime/make.sh runs it)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from chuteflow.analysis import ke_trend
from chuteflow.config import tomllib
from chuteflow.constants import STEADY_TOL
from chuteflow.io import read_thermo

K = 8


def last_spans(t: np.ndarray, e: np.ndarray, avg: float):
    """(k, change, err) of the KE's straight line over the last k avg of (t, e), for each
    k = 1 .. K the series is long enough for (:func:`ke_trend`, as the judge reads a window)."""
    for k in range(1, K + 1):
        if t[-1] - t[0] < k * avg - 1e-9:
            return
        sel = t >= t[-1] - k * avg - 1e-9
        rel, err, _ = ke_trend(t[sel], e[sel])
        yield k, rel, err


def spans(t: np.ndarray, e: np.ndarray, avg: float, tol: float, rate: bool
          ) -> tuple[int, float, float] | None:  # fmt: skip
    """The shortest k whose last k avg of (t, e) is flat to tol at 2 sigma (as a rate per avg
    where ``rate``): (k, change, err), or None."""
    for k, rel, err in last_spans(t, e, avg):
        c, s = (rel / k, err / k) if rate else (rel, err)
        if abs(c) + 2.0 * s <= tol:
            return k, c, s
    return None


def first_stop(t: np.ndarray, e: np.ndarray, avg: float, tol: float, rate: bool) -> str:
    """When and on which span a judge trying k = 1 .. K at each thermo row would have stopped."""
    for n in range(3, t.size + 1):
        hit = spans(t[:n], e[:n], avg, tol, rate)
        if hit is not None:
            k, c, s = hit
            return (f"{t[n - 1]:.0f} tau, k = {k} (span from {t[n - 1] - k * avg:.0f} tau), "
                    f"{c:+.3f} +- {s:.3f}")  # fmt: skip
    return "never"


def main(runs: list[str]) -> int:
    for run in map(Path, runs):
        r = tomllib.loads((run / "config.toml").read_text()).get("run", {})
        avg, tol = float(r.get("average_time", 50.0)), float(r.get("steady_tol", STEADY_TOL))
        th = read_thermo(run / "thermo.csv")
        flow = th["phase"] == "flow"
        t, e = th["time"][flow], th["ke_per_grain"][flow]
        t = t - t[0]
        row = [f"{rel:+.2f}+-{err:.2f}" for _, rel, err in last_spans(t, e, avg)]
        print(f"{run.name}: {t[-1]:.0f} tau of flow; KE change over the last k x {avg:g} tau, "
              f"k = 1..{len(row)}: {'  '.join(row)}")  # fmt: skip
        print(f"  first flat to {tol:g} at 2 sigma over the span: "
              f"{first_stop(t, e, avg, tol, False)}")  # fmt: skip
        print(f"  first flat to {tol:g} per {avg:g} tau at 2 sigma: "
              f"{first_stop(t, e, avg, tol, True)}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
