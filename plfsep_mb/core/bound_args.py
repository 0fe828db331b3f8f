"""The push kernels' arguments bound once per run into one numba structref (`BoundArgs`).

A call from Python unboxes every array argument (~40 ns each: a meminfo made and freed per array);
forces_and_loads and advance take ~60 each, every step. Bound here once, a step's call unboxes one
pointer (measured: 0.2 us per call against 3.0 us for 60 arrays, both through the compiled entry
point). The structref holds references to the very arrays, so the kernels' in-place updates are
the state's. `bind` is compiled for the argument types it first sees (cached on disk like the
kernels); `core.push.forces_and_loads_bound` and `advance_bound` unpack the tuples.
"""

from __future__ import annotations

from numba import njit, types
from numba.experimental import structref
from numba.extending import overload


@structref.register
class BoundArgsType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(t)) for name, t in fields)


class BoundArgs(structref.StructRefProxy):
    """forces: forces_and_loads' arguments after t; advance: advance's after (t, dt, rule, steps,
    n_cells, q) (tuples, opaque to Python)."""


structref.define_boxing(BoundArgsType, BoundArgs)


def _new_bound(forces, advance):
    raise NotImplementedError("compiled only (numba overload below)")


def bound_type(forces, advance) -> BoundArgsType:
    """The numba type of `bind`'s result for argument tuples of numba types forces, advance: it follows
    the tuples' types, so one cached `bind` per distinct layout."""
    return BoundArgsType([("forces", forces), ("advance", advance)])


@overload(_new_bound)
def _new_bound_typed(forces, advance):
    typ = bound_type(forces, advance)

    def impl(forces, advance):
        b = structref.new(typ)
        b.forces = forces
        b.advance = advance
        return b
    return impl


@njit(cache=True)
def bind(forces, advance):
    """BoundArgs of the two argument tuples."""
    return _new_bound(forces, advance)
