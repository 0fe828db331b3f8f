"""exp and log written out for loops the compiler can vectorize (the core's gas and heat kernels).

numba has no vector math library here (no SVML in llvmlite), and a call of the C library's exp, log or
pow stops a loop from vectorizing. These are the textbook reductions, within 2 ulp of the library
(tests/test_gas_heat.py). `FAST`: the round-off-level fastmath freedoms of the kernels that use them
(no finite-math assumption: NaN checks stay valid).
"""
from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

#: round-off-level freedoms that let the subcell and link loops vectorize (no finite-math assumption:
#: the NaN checks stay valid)
FAST = {"reassoc", "nsz", "contract"}

# --- exp and log written out for loops the compiler can vectorize ------------------------------------
# The library's exp, log and pow are calls that stop a loop from being vectorized (no vector math library
# here) and cost 4-11 ns each; these are the textbook reductions (x = 2^e m, ln m = 2 atanh z,
# z = (m - 1)/(m + 1); exp y = 2^k exp r, |r| <= ln2 / 2) with Taylor polynomials truncated below 1e-17,
# ~1 ns each in a vector loop; within 2 ulp of the library (tests/test_gas_heat.py). Compiled without
# `reassoc` so that the split ln 2 = LN2_HI + LN2_LO keeps its accuracy, so not inlined by numba (that would
# give them the caller's flags: 100 ulp at e^-700) but by LLVM, which keeps each instruction's flags. In
# a scalar loop with branches the library is faster (their Horner chains are long).

@intrinsic
def _float_bits(typingctx, x):
    """The IEEE 754 bits of a float64, as int64."""
    if x != types.float64:
        return None

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.IntType(64))
    return types.int64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, b):
    """The float64 whose IEEE 754 bits are b."""
    if b != types.int64:
        return None

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.int64), codegen


@intrinsic
def sqrt_vec(typingctx, x):
    """sqrt x (float64) as LLVM's sqrt intrinsic: the correctly rounded IEEE 754 root, as the C library's (NaN
    for x < 0), but never the library call that numba otherwise emits for math.sqrt where it cannot show
    x >= 0, which stops a loop from vectorizing."""
    if x != types.float64:
        return None

    def codegen(context, builder, sig, args):
        fn = builder.module.declare_intrinsic("llvm.sqrt", [ir.DoubleType()])
        return builder.call(fn, args)
    return types.float64(types.float64), codegen


LN2_HI = 6.93147180369123816490e-01   # ln 2 to 32 bits: k LN2_HI is exact for |k| < 2^20 (fdlibm's split)
LN2_LO = 1.90821492927058770002e-10
INV_LN2 = 1.44269504088896338700e+00
SQRT2 = 1.4142135623730951
MIN_NORMAL = 2.2250738585072014e-308
MAX_FLOAT = 1.7976931348623157e308
LOG_SERIES = tuple(1.0 / (2 * k + 1) for k in range(11, 0, -1))     # 1/23, 1/21, ..., 1/3
EXP_SERIES = tuple(1.0 / math.factorial(n) for n in range(13, -1, -1))   # 1/13!, ..., 1/1!, 1/0!


@njit(cache=True, fastmath={"contract"}, error_model="numpy")
def _horner(x, coefs):
    """sum_i coefs[i] x^(n - 1 - i) (highest power first)."""
    p = 0.0
    for c in coefs:
        p = c + x * p
    return p


@njit(cache=True, fastmath={"contract"}, error_model="numpy")
def log_vec(x):
    """ln x (x positive, normal, finite; NaN otherwise): x = 2^e m, m in [sqrt(1/2), sqrt 2),
    ln m = 2 (z + z^3/3 + ... + z^23/23), |z| <= 0.172 (next term < 1e-19 relative)."""
    b = _float_bits(x)
    e = (b >> 52) - 1023
    m = _bits_float((b & 0x000FFFFFFFFFFFFF) | 0x3FF0000000000000)   # [1, 2)
    big = m > SQRT2
    m = 0.5 * m if big else m
    fe = float(e + 1 if big else e)
    z = (m - 1.0) / (m + 1.0)        # m - 1 exact
    w = z * z
    p = _horner(w, LOG_SERIES)       # ln m = 2 z + 2 z w p
    r = fe * LN2_HI + (fe * LN2_LO + (2.0 * z + 2.0 * z * (w * p)))
    return r if (x >= MIN_NORMAL and x <= MAX_FLOAT) else math.nan


@njit(cache=True, fastmath={"contract"}, error_model="numpy")
def exp_vec(y):
    """e^y for y in [-708, 709] (held there outside; NaN gives NaN): y = k ln 2 + r, |r| <= ln2 / 2,
    e^r by its Taylor polynomial to r^13/13! (next term < 5e-18 relative)."""
    y = min(max(y, -708.0), 709.0)
    k = math.floor(y * INV_LN2 + 0.5)
    r = (y - k * LN2_HI) - k * LN2_LO
    p = _horner(r, EXP_SERIES)
    return p * _bits_float((np.int64(k) + 1023) << 52)
