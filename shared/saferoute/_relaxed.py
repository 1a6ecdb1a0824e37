"""Loads and stores of array items that another thread reads or writes meanwhile (numba).

LLVM "monotonic" (C++ ``memory_order_relaxed``) atomics: each load reads memory, never a value
the compiler kept in a register or hoisted out of a loop, and sees some value another thread
stored there (never a torn one); each store reaches memory. No ordering between different
items and no fence: on x86-64 both are a plain ``mov``. For search sides that share bounds
which are safe to read late (:func:`saferoute.planner._both_ways`).
"""

from __future__ import annotations

from typing import Any

from numba.core import cgutils, types
from numba.extending import intrinsic

_item_pointer: Any = cgutils.get_item_pointer


def _align(context: Any, aryty: Any) -> int:
    return int(context.get_abi_sizeof(context.get_data_type(aryty.dtype)))


def _load(typingctx: Any, a: Any, i: Any) -> Any:
    sig = a.dtype(a, i)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        ptr = _item_pointer(context, builder, sig.args[0], ary, [args[1]])
        return builder.load_atomic(ptr, "monotonic", _align(context, sig.args[0]))

    return sig, codegen


def _store(typingctx: Any, a: Any, i: Any, v: Any) -> Any:
    sig = types.void(a, i, v)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> None:
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        ptr = _item_pointer(context, builder, sig.args[0], ary, [args[1]])
        val = context.cast(builder, args[2], sig.args[2], sig.args[0].dtype)
        builder.store_atomic(val, ptr, "monotonic", _align(context, sig.args[0]))

    return sig, codegen


# typed by the arguments the compiled caller passes, not by Python's call
load_relaxed: Any = intrinsic(_load)
"""``load_relaxed(a, i)``: ``a[i]`` (1-D array, integer index, no bounds check)."""
store_relaxed: Any = intrinsic(_store)
"""``store_relaxed(a, i, v)``: ``a[i] = v`` (cast to the array's type)."""
