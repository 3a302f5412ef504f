"""What the analyses share: the freud-style base class, the fits' evaluation cap, a
weighted linear least-squares fit and the jackknife's standard error."""

from __future__ import annotations

from typing import Any

import numpy as np


class Analysis:
    """An analysis in freud's manner: parameters in the constructor, ``compute(...)`` returns
    the object, its results are properties that refuse to be read before ``compute``
    (:class:`~chuteflow.results.result`), ``to_dict()`` gives them as ``summary.json`` holds
    them and ``plot(ax)`` draws them."""

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError

    def plot(self, ax: Any = None) -> Any:
        raise NotImplementedError(f"{type(self).__name__} draws nothing")

    @staticmethod
    def _axis(ax: Any) -> Any:
        if ax is None:
            import matplotlib.pyplot as plt

            _, ax = plt.subplots()
        return ax


#: Evaluations a least-squares fit may take from one start. The fits of real runs converge in
#: under 150 (the quick job and its A = 0 twin); a start that has not converged by then does
#: not (on a 4 d test bed, 20 000 evaluations and 10 s each, then a failure).
MAXFEV = 2000


def scatter_over(rows: list[dict[str, Any]], keys: Any,
                 minimum: int) -> tuple[dict[str, list[float]], dict[str, float]]:  # fmt: skip
    """Each key's values over ``rows`` (dicts of numbers; NaN where missing or None) and their
    standard deviation over the finite ones (n - 1 degrees of freedom; NaN under
    ``minimum``): the scatter of one number measured on several spans of a flow."""
    values, sd = {}, {}
    for key in keys:
        x = np.array([np.nan if r.get(key) is None else r[key] for r in rows], float)
        values[key] = x.tolist()
        ok = x[np.isfinite(x)]
        sd[key] = float(np.std(ok, ddof=1)) if ok.size >= minimum else float("nan")
    return values, sd


def jackknife_se(x: np.ndarray) -> float:
    """The delete-one jackknife's standard error from the n values without one block each:
    sqrt((n - 1) / n * sum (x_i - mean x)^2)."""
    n = x.size
    return float(np.sqrt((n - 1) / n * ((x - x.mean()) ** 2).sum()))


def normal_inverse(X: np.ndarray) -> np.ndarray:
    """(X' X)^-1 of a design or Jacobian ``X`` (the pseudo-inverse where it is singular), with
    its columns scaled to unit length first: where they differ by many orders of magnitude (an
    exponential's column grows to e^30 on a span 30 relaxation times long) the pseudo-inverse
    of the unscaled product drops the small directions as round-off, and an error of 0 comes
    out."""
    X = np.asarray(X, float)
    s = np.linalg.norm(X, axis=0)
    s = np.where(s > 0, s, 1.0)
    Xs = X / s
    return np.linalg.pinv(Xs.T @ Xs) / np.outer(s, s)


def linear_fit(X: np.ndarray, y: np.ndarray, with_cov: bool = False) -> tuple[Any, ...]:
    """Least squares y ~ X c: the coefficients, their standard errors (from the residuals'
    variance) and the rms residual; with ``with_cov`` the covariance too."""
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    res = y - X @ coef
    cov = normal_inverse(X) * float(res @ res) / max(len(y) - X.shape[1], 1)
    out = (coef, np.sqrt(np.abs(np.diag(cov))), float(np.sqrt(np.mean(res**2))))
    return (*out, cov) if with_cov else out
