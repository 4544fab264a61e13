"""Small numba building blocks for the CPU renderer that numba does not offer: a cache prefetch hint and
an inlined float32 exp.

Why they exist (measured on the 1M-Gaussian 512x512 ``sago bench render`` scene, 2 cores):

* ``prefetch_row``: the rasteriser reads the Gaussians of a tile in depth order, i.e. at random places
  in a 64 MB array; asking for the row a few list entries ahead overlaps those cache misses (raster
  phase 117 ms -> 72 ms).
* ``fast_exp``: ``math.exp`` is a libm call that the projection made once per Gaussian (about 9 ms of
  its 40 ms); the polynomial below is inlined and accurate to about 2 ulp.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def prefetch_row(typingctx, arr, i):
    """Hints the CPU to fetch the cache line of ``arr[i, 0]`` (a 2D C-contiguous array); no effect on
    results, and safe for any ``i`` inside the array."""
    sig = types.void(arr, i)

    def codegen(context, builder, signature, args):
        aryty, idxty = signature.args
        ary = context.make_array(aryty)(context, builder, args[0])
        row = context.cast(builder, args[1], idxty, types.intp)
        zero = context.get_constant(types.intp, 0)
        ptr = cgutils.get_item_pointer2(
            context, builder, ary.data, cgutils.unpack_tuple(builder, ary.shape),
            cgutils.unpack_tuple(builder, ary.strides), aryty.layout, [row, zero],
            wraparound=False, boundscheck=False,
        )  # fmt: skip
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0")
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])  # read, keep in all levels, data
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _pow2i(typingctx, n):
    """2**n as float32 for an int32 n in [-126, 127], written straight into the exponent field."""
    sig = types.float32(types.int32)

    def codegen(context, builder, signature, args):
        i32 = ir.IntType(32)
        bits = builder.shl(builder.add(args[0], i32(127)), i32(23))
        return builder.bitcast(bits, ir.FloatType())

    return sig, codegen


_LOG2E = np.float32(1.0 / math.log(2.0))
_LN2_HI = np.float32(0.693359375)  # ln 2 split in two (Cody-Waite) so that n * ln2 stays exact
_LN2_LO = np.float32(-2.12194440e-4)


@njit(fastmath=True, inline="always", cache=True)
def fast_exp(x):
    """exp(x) for a float32 ``x``, within about 2 ulp; inputs are clamped to [-87, 88] (no denormals,
    no overflow)."""
    x = min(max(np.float32(x), np.float32(-87.0)), np.float32(88.0))
    n = np.int32(x * _LOG2E + np.float32(200.5)) - np.int32(200)  # round to nearest; the sum is > 0
    fn = np.float32(n)
    f = (x - fn * _LN2_HI) - fn * _LN2_LO  # |f| <= ln2 / 2
    p = np.float32(1.0 / 5040.0)
    p = p * f + np.float32(1.0 / 720.0)
    p = p * f + np.float32(1.0 / 120.0)
    p = p * f + np.float32(1.0 / 24.0)
    p = p * f + np.float32(1.0 / 6.0)
    p = p * f + np.float32(0.5)
    p = p * f + np.float32(1.0)
    p = p * f + np.float32(1.0)
    return p * _pow2i(n)
