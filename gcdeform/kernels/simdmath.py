"""Branch-free ``log`` and ``atan2`` that LLVM can vectorize inside numba loops.

Numba lowers ``math.log`` and ``math.atan2`` to scalar libm calls, which stop
LLVM from vectorizing the loop they sit in; the Green Coordinates kernel spends
most of its time in exactly these two functions. The versions here are plain
arithmetic and selects, so a loop over SIMD lanes stays vectorized. Callers
compile with ``error_model="numpy"``: with numba's default Python error model
every division gets a ZeroDivisionError branch, which also stops vectorization.

All follow classic, well-studied reductions:

* ``log_ratio(a, b) = log(a / b)``: fdlibm's ``__ieee754_log`` reduction
  (m = 2^-k x in [sqrt(1/2), sqrt(2)], log m = 2 atanh s = 2s + s R(s^2),
  s = (m-1)/(m+1)) applied to a and b at once, so that the division a / b
  the caller would need and the division for s are one; a / b is never
  formed, so it may even lie outside the float64 range. The exponents and
  mantissas come from the IEEE-754 bits through bitcast intrinsics, which
  vectorize like any other arithmetic. Error < 2 ulp.
* ``log_inplace``: fdlibm's log itself over a whole array (error < 1 ulp),
  through an int64 view of it, for kernels that take the logs of a buffer.
* ``atan2``: Cephes' ``atan`` rational approximation on [0, 0.66] after the
  reduction t = min/max (and t -> (t-1)/(t+1) above 0.66, in the same
  division), then the octant fix-up. Error < 2 ulp.

Divisions are what these cost (a vector division takes as long as some ten
multiplications and does not get faster with wider vectors), so they are
written to need as few as possible: one in ``log_ratio``, two in ``atan2``.

``prefer_512bit_vectors()`` asks LLVM for 512-bit vectors in the function
that calls it; ``tests/test_simdmath.py`` checks the functions against
long-double references over many decades of input.
"""

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from .jit import KERNEL, KERNEL_FMA

_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_LG1 = 6.666666666666735130e-01
_LG2 = 3.999999999940941908e-01
_LG3 = 2.857142874366239149e-01
_LG4 = 2.222219843214978396e-01
_LG5 = 1.818357216161805012e-01
_LG6 = 1.531383769920937332e-01
_LG7 = 1.479819860511658591e-01
_SQRT2 = 1.4142135623730951

_MANT_MASK = 0x000FFFFFFFFFFFFF
_ONE_BITS = 0x3FF0000000000000


@intrinsic
def _float_bits(typingctx, x):
    """The IEEE-754 bits of a float64 as an int64 (a register move, no call)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))
    return types.int64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, bits):
    """The float64 whose IEEE-754 bits are the int64 ``bits``."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.int64), codegen


@intrinsic
def prefer_512bit_vectors(typingctx):
    """Mark the calling function for 512-bit vector code (no-op at run time).

    LLVM's x86 backend picks 256-bit vectors on AVX-512 CPUs unless a
    function carries the ``"prefer-vector-width"="512"`` attribute (what
    clang's ``-mprefer-vector-width=512`` sets); numba has no option for it,
    so the codegen adds it to the function being compiled (a string
    attribute, which llvmlite's attribute set does not list, hence
    ``set.add``). The kernel's loops are latency-bound: twice the lanes per
    instruction keeps twice as many points in flight. Harmless on CPUs
    without AVX-512.
    """
    def codegen(context, builder, signature, args):
        set.add(builder.function.attributes, '"prefer-vector-width"="512"')
        return context.get_dummy_value()
    return types.none(), codegen


@njit(**KERNEL_FMA, inline="always")
def log_ratio(a, b):
    """log(a / b) for finite, normal, positive a and b; never forms a / b.

    With a = 2^ka ma and b = 2^kb mb (1 <= ma, mb < 2), log(a/b) =
    (ka - kb) log 2 + log(ma/mb), and log(ma/mb) = 2 atanh(s) with
    s = (ma - mb) / (ma + mb) -- the one division, which also stands for the
    division a / b (ma - mb is exact: ma/mb is within a factor 2 of 1).
    """
    ia = _float_bits(a)
    ib = _float_bits(b)
    k = np.float64((ia >> 52) - (ib >> 52))
    ma = _bits_float((ia & _MANT_MASK) | _ONE_BITS)
    mb = _bits_float((ib & _MANT_MASK) | _ONE_BITS)
    # ma/mb in (1/2, 2) -> [sqrt(1/2), sqrt(2)] by an exact power of two
    up = ma > _SQRT2 * mb
    down = ma * _SQRT2 < mb
    ma = ma * 0.5 if up else (ma * 2.0 if down else ma)
    k = k + 1.0 if up else (k - 1.0 if down else k)
    s = (ma - mb) / (ma + mb)
    z = s * s
    w = z * z
    t1 = w * (_LG2 + w * (_LG4 + w * _LG6))
    t2 = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7)))
    return k * _LN2_HI + ((s * (t1 + t2) + k * _LN2_LO) + 2.0 * s)


@njit(**KERNEL, inline="always")
def log_inplace(x, mant, expo):
    """Replace ``x[j]`` by ``log(x[j])`` for finite, normal, positive ``x``.

    ``mant`` (int64) and ``expo`` (float64) are scratch arrays of ``x.size``.
    Two passes so that each loop touches one view of a buffer (no aliasing).
    """
    xi = x.view(np.int64)
    for j in range(x.size):
        bits = xi[j]
        expo[j] = np.float64((bits >> 52) - 1023)
        mant[j] = (bits & _MANT_MASK) | _ONE_BITS
    m = mant.view(np.float64)
    for j in range(x.size):
        mj = m[j]
        kj = expo[j]
        big = mj > _SQRT2
        mj = mj * 0.5 if big else mj
        kj = kj + 1.0 if big else kj
        f = mj - 1.0
        s = f / (2.0 + f)
        z = s * s
        w = z * z
        t1 = w * (_LG2 + w * (_LG4 + w * _LG6))
        t2 = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7)))
        r = t2 + t1
        hfsq = 0.5 * f * f
        x[j] = kj * _LN2_HI - ((hfsq - (s * (hfsq + r) + kj * _LN2_LO)) - f)


_AP0 = -8.750608600031904122785e-1
_AP1 = -1.615753718733365076637e1
_AP2 = -7.500855792314704667340e1
_AP3 = -1.228866684490136173410e2
_AP4 = -6.485021904942025371773e1
_AQ0 = 2.485846490142306297962e1
_AQ1 = 1.650270098316988542046e2
_AQ2 = 4.328810604912902668951e2
_AQ3 = 4.853903996359136964868e2
_AQ4 = 1.945506571482613964425e2
_MOREBITS = 6.123233995736765886130e-17
_PIO4 = 0.7853981633974483
_PIO2 = 1.5707963267948966
_PI = 3.141592653589793


@njit(**KERNEL_FMA, inline="always")
def atan2(y, x):
    """atan2(y, x) in [-pi, pi] for finite y, x; atan2(0, 0) = 0, atan2(+-0, x < 0) = pi.

    Selects only, no branches; two divisions.
    """
    ax = abs(x)
    ay = abs(y)
    hi = max(ax, ay)
    lo = min(ax, ay)
    # t = lo / hi in [0, 1]; above 0.66 use z = (t - 1) / (t + 1) = (lo - hi) / (lo + hi)
    # and atan t = pi/4 + atan z: one division either way
    big = lo > 0.66 * hi
    z = (lo - hi if big else lo) / (lo + hi if big else (hi if hi > 0.0 else 1.0))
    z2 = z * z
    p = (((_AP0 * z2 + _AP1) * z2 + _AP2) * z2 + _AP3) * z2 + _AP4
    q = ((((z2 + _AQ0) * z2 + _AQ1) * z2 + _AQ2) * z2 + _AQ3) * z2 + _AQ4
    r = z + z * (z2 * p / q)
    r = r + (_PIO4 + 0.5 * _MOREBITS) if big else r
    r = (_PIO2 - r) + _MOREBITS if ay > ax else r
    r = (_PI - r) if x < 0.0 else r
    return -r if y < 0.0 else r

