"""A kernel bound to its first call's argument types gives what the dispatcher gives, passes the
defaults of omitted parameters, and, with the type check on (as in the test suite), refuses a call
whose argument types changed instead of reading them as the bound ones."""

from __future__ import annotations

from collections import namedtuple

import numba
import numpy as np
import pytest

from agv_vehicle import bound_kernel
from agv_vehicle.bound_kernel import BoundKernel

Pair = namedtuple("Pair", "a b")


@numba.njit(cache=False)
def weighted_sum(pair, out, weight=2.0):
    for i in range(out.size):
        out[i] = pair.a[i] + weight * pair.b[i]
    return out.sum()


def test_a_bound_call_gives_what_the_dispatcher_gives_with_the_defaults_passed():
    bound = BoundKernel(weighted_sum)
    pair, out = Pair(np.arange(3.0), np.ones(3)), np.empty(3)
    first = bound(pair, out)                 # through the dispatcher: binds
    assert bound.entry is not None and bound.defaults == (2.0,)
    again = bound(Pair(np.arange(3.0) * 2.0, np.ones(3)), out)   # through the bound variant
    assert first == weighted_sum(pair, np.empty(3)) == 9.0
    assert again == weighted_sum(Pair(np.arange(3.0) * 2.0, np.ones(3)), np.empty(3)) == 12.0
    np.testing.assert_array_equal(out, [2.0, 4.0, 6.0])


@pytest.mark.parametrize("changed", ["float32", "readonly", "strided", "int"])
def test_changed_argument_types_are_refused_when_checked(monkeypatch, changed):
    monkeypatch.setattr(bound_kernel, "CHECK_TYPES", True)
    bound = BoundKernel(weighted_sum)
    bound(Pair(np.zeros(3), np.zeros(3)), np.empty(3))
    b = {"float32": np.zeros(3, np.float32), "strided": np.zeros(6)[::2], "int": np.zeros(3, np.int64),
         "readonly": np.zeros(3)}[changed]
    b.flags.writeable = changed != "readonly"
    with pytest.raises(TypeError, match="weighted_sum called with other argument types than at its first call"):
        bound(Pair(np.zeros(3), b), np.empty(3))
