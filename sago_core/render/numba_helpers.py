"""Small numba building blocks that numba does not offer: a cache prefetch hint, an inlined float32 exp
(the CPU renderer's) and a stable radix sort by unsigned keys (the renderer's per-tile depth sort, the
split's sweeps).

Why they exist (the measurements are in docs/app.md, The CPU renderer's choices):

* ``prefetch_row``: the rasteriser reads the Gaussians of a tile in depth order, i.e. at random places
  in a 64 MB array; asking for the row a few list entries ahead overlaps those cache misses.
* ``fast_exp``: ``math.exp`` is a libm call that the projection would make once per Gaussian, a good
  share of its time; the polynomial below is inlined and accurate to about 2 ulp.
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


_RADIX_BITS = 10  # digit width of the radix sort (a tile's list holds ~1000 entries)
_INSERTION_MAX = 24  # lists up to this length are insertion-sorted


@njit(cache=True, nogil=True)
def sort_by_key(keys, vals):
    """Sorts ``vals`` ``[n]`` in place by ``keys`` ``[n]`` (an unsigned integer type, overwritten), stably:
    insertion sort for short lists, else an LSD radix sort in as few passes of at most ``_RADIX_BITS``
    bits as the key range needs, all histograms counted in one sweep."""
    n = keys.shape[0]
    if n <= _INSERTION_MAX:
        for s in range(1, n):
            k = keys[s]
            v = vals[s]
            j = s
            while j > 0 and keys[j - 1] > k:
                keys[j] = keys[j - 1]
                vals[j] = vals[j - 1]
                j -= 1
            keys[j] = k
            vals[j] = v
        return
    lo = keys[0]
    hi = keys[0]
    for s in range(n):
        lo = min(lo, keys[s])
        hi = max(hi, keys[s])
    span = hi - lo
    width = 0
    while width < 8 * keys.itemsize and (span >> np.uint32(width)) > 0:
        width += 1
    passes = (width + _RADIX_BITS - 1) // _RADIX_BITS
    if passes == 0:
        return
    digit = (width + passes - 1) // passes
    nbins = 1 << digit
    mask = np.uint32(nbins - 1)
    hist = np.zeros((passes, nbins), np.int32)
    for s in range(n):
        k = keys[s] - lo
        keys[s] = k
        for p in range(passes):
            hist[p, (k >> np.uint32(p * digit)) & mask] += 1
    ka, va = keys, vals
    kb = np.empty_like(keys)
    vb = np.empty_like(vals)
    for p in range(passes):
        tot = 0
        for d in range(nbins):
            cnt = hist[p, d]
            hist[p, d] = tot
            tot += cnt
        shift = np.uint32(p * digit)
        for s in range(n):
            d = (ka[s] >> shift) & mask
            q = hist[p, d]
            hist[p, d] = q + 1
            kb[q] = ka[s]
            vb[q] = va[s]
        ka, kb = kb, ka
        va, vb = vb, va
    if passes % 2 == 1:  # the result ended in the scratch arrays
        vals[:] = va
