"""Calls of compiled (numba) kernels without the dispatcher's type search on every call (no ROS).

A numba dispatcher finds the compiled variant of a call from the types of its arguments, on every
call. For a kernel that takes named tuples of arrays (the DIA's and the estimator's: a sample's
inputs, the vehicle's constants, the work arrays) that search costs more than the arithmetic: a
kernel with five such arguments that does nothing took 7.7-13.8 us a call on this machine, its
compiled variant's entry point called directly 2.7 us, and a DIA sample makes about seven of these
calls.

A :class:`BoundKernel` belongs to one call site. Its first call goes through the dispatcher (which
compiles, or loads from the cache, the variant for those argument types) and binds that variant;
later calls go to its entry point. The call site must keep its argument types: the same array
dtypes, dimensions, layouts and writability, the same kinds of scalars. Where it does not, the
variant would read the arguments as the bound types. So with ``AGV_CHECK_KERNEL_TYPES=1`` (the
test suite sets it) every call compares its arguments' layout with the first call's (``layout_of``)
and, where it differs, numba's own types, and raises TypeError naming the kernel and the argument
that changed; ``AGV_KERNEL_DISPATCH=1`` sends every call through the dispatcher (for a comparison,
or to rule this out).
"""

from __future__ import annotations

import os

import numpy as np
from numba.core import types

CHECK_TYPES = os.environ.get("AGV_CHECK_KERNEL_TYPES", "") == "1"
DISPATCH_ALWAYS = os.environ.get("AGV_KERNEL_DISPATCH", "") == "1"


_SCALAR_KINDS = {float: "f8", np.float64: "f8", int: "i8", np.int64: "i8", bool: "b", np.bool_: "b"}


def layout_of(value):
    """What numba's typing of ``value`` depends on, found cheaply: an array's dtype, dimensions,
    contiguity, writability and alignment, a tuple's type and its items', a scalar's kind. (numba's
    own typeof of a named tuple of arrays takes tens of microseconds in Python; this is the
    check's fast path, and numba's typing decides where the two disagree.)"""
    if type(value) is np.ndarray:
        f = value.flags
        return (value.dtype.str, value.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned)
    if isinstance(value, tuple):
        return (type(value), tuple(layout_of(v) for v in value))
    return _SCALAR_KINDS.get(type(value), type(value))


class BoundKernel:
    """``kernel`` (a numba dispatcher) called through the variant of its first call's types."""

    __slots__ = ("kernel", "entry", "signature", "defaults", "layout")

    def __init__(self, kernel):
        self.kernel = kernel
        self.entry = None
        self.signature: tuple | None = None
        self.defaults: tuple = ()          # the values of the parameters the call site omits
        self.layout = None                 # layout_of the first call's arguments

    def types_of(self, args) -> tuple:
        return tuple(self.kernel.typeof_pyval(a) for a in args)

    def __call__(self, *args):
        if DISPATCH_ALWAYS:
            return self.kernel(*args)
        entry = self.entry
        if entry is not None and not CHECK_TYPES:
            return entry(*args, *self.defaults)
        if entry is None:
            result = self.kernel(*args)          # compiles or loads the variant of these types
            self.signature = self.types_of(args)
            self.layout = layout_of(args)
            self.entry, self.defaults = self._variant(self.signature)
            return result
        if layout_of(args) != self.layout:
            signature = self.types_of(args)
            if signature != self.signature:
                changed = [f"argument {i}: {now} (bound: {was})"
                           for i, (was, now) in enumerate(zip(self.signature, signature)) if was != now]
                raise TypeError(f"{self.kernel.__name__} called with other argument types than at its first "
                                "call: " + "; ".join(changed))
        return entry(*args, *self.defaults)

    def _variant(self, signature: tuple) -> tuple:
        """(entry point, the defaults of the parameters not given) of the compiled variant for
        ``signature``: numba keys a variant by every parameter, an omitted one by its default,
        and the entry point takes them all."""
        found = [(cres.entry_point, tuple(t.value for t in key[len(signature):]))
                 for key, cres in self.kernel.overloads.items()
                 if key[:len(signature)] == signature
                 and all(isinstance(t, types.Omitted) for t in key[len(signature):])]
        if len(found) != 1:
            raise RuntimeError(f"{self.kernel.__name__}: {len(found)} compiled variants for {signature}")
        return found[0]
