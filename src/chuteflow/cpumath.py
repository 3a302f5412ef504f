"""Two numerical primitives of the CPU kernels, written for LLVM: ``exp_neg`` and ``fma``.

``exp_neg(t)`` = exp(-t) for the CPU's cohesive law (eq. 6) in a form LLVM can vectorize.

``math.exp`` is a call into libm, which keeps a loop that evaluates eq. 6 scalar (about 7 ns a
call on this project's 2-core machine). ``exp_neg`` is plain arithmetic instead: Cody-Waite range
reduction exp(-t) = 2^-n exp(-r) with n = rint(t / ln 2) and |r| <= ln(2)/2, a degree-13 Taylor
polynomial for exp(-r) (truncation below 2e-18 relative), and 2^-n made from its IEEE bits, so a
loop of contacts or gap pairs runs four at a time (AVX2), about 1 ns per evaluation.

Accuracy (``tests/test_contact_law.py``): within 2 ulp of ``math.exp(-t)`` (relative error
< 4.5e-16) for 0 <= t <= 708; 0 for t > 708, where exp(-t) < 3.3e-308 (subnormal or zero);
NaN for NaN. The GPU keeps its own ``math.exp`` (``engine/cuda.py``); the two agree to round-off.

``fma(a, b, c)`` = a * b + c with one rounding, always (``llvm.fma``). The integrator's kicks and
drifts use it so that their rounding never depends on whether LLVM chose to fuse a multiply and
an add where the same step is compiled twice (the kick inside the pair pass and at the start of
a call): without it a run cut into calls differs from the run in one call by round-off.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

LN2_HI = 6.93147180369123816490e-01  # ln 2 to 32 bits: n * LN2_HI is exact for n < 2^20
LN2_LO = 1.90821492927058770002e-10  # ln 2 - LN2_HI
LOG2E = 1.0 / math.log(2.0)
T_MAX = 708.0  # exp(-T_MAX) = 3.3e-308, just above the smallest normal double

# 1/m! for m = 13 down to 0: Horner's order.
_TAYLOR = tuple(1.0 / math.factorial(m) for m in range(13, -1, -1))


@intrinsic
def _bits_to_float(typingctx, bits):
    """The float64 whose IEEE-754 bits are the int64 ``bits`` (one vectorizable bitcast)."""
    if not isinstance(bits, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@intrinsic
def fma(typingctx, a, b, c):
    """a * b + c rounded once (float64 arguments: numba casts to them)."""
    if not all(isinstance(x, (types.Float, types.Integer)) for x in (a, b, c)):
        return None

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return types.float64(types.float64, types.float64, types.float64), codegen


@numba.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def exp_neg(t):
    """exp(-t) for t >= 0 (see the module's docstring for the error bound)."""
    tc = min(t, T_MAX)
    n = np.rint(tc * LOG2E)
    r = (tc - n * LN2_HI) - n * LN2_LO
    p = _TAYLOR[0]
    for c in _TAYLOR[1:]:
        p = p * -r + c
    scale = _bits_to_float((1023 - np.int64(n)) << 52)  # 2^-n, a normal number for n <= 1022
    big = 0.0 if t > T_MAX else t  # t > T_MAX: 0; NaN stays NaN
    return p * scale if t <= T_MAX else big
