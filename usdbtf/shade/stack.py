"""A float32 scratch array on the stack of a numba kernel.

Why: LLVM vectorises a loop that gathers from one array and stores into another only when it can
prove the two never overlap. Every heap array, whether passed in or made by np.empty, is a pointer
it cannot tell apart from the gathered array, so the loop over shadow-map lookups stayed scalar.
A buffer in the kernel's own stack frame is provably distinct, and the same loop vectorises with
gathers: benchmarks/bench_kernel.py went from 56 to 148 M evaluations/s with this buffer.
"""

from __future__ import annotations

from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def stack_f32(typingctx, size):
    """stack_f32(N) with N a constant int: an uninitialised (N,) float32 array in the calling
    function's stack frame. It lives as long as that call: never return it or store it."""
    if not isinstance(size, types.IntegerLiteral) or size.literal_value < 1:
        return None
    n = size.literal_value
    array_type = types.Array(types.float32, 1, "C")

    def codegen(context, builder, signature, args):
        element = context.get_value_type(types.float32)
        itemsize = context.get_abi_sizeof(element)
        array = context.make_array(array_type)(context, builder)
        context.populate_array(
            array,
            data=cgutils.alloca_once(builder, element, size=n),
            shape=[context.get_constant(types.intp, n)],
            strides=[context.get_constant(types.intp, itemsize)],
            itemsize=context.get_constant(types.intp, itemsize),
            meminfo=None,
        )
        return array._getvalue()

    return array_type(size), codegen
