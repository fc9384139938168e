"""A numba array type for arrays that compiled code borrows: it never reference-counts them.

The body kernel's fields (dynamics.online_state) are arrays that the Python `BodyKernel` owns for the
kernel's whole life; the compiled step only borrows them (their meminfo is null). numba still counts a
plain array wherever it is read from a struct, passed to a function, or held in a variable across a call:
a call of `NRT_incref` and one of `NRT_decref` each time, which return at once on the null meminfo but
cost their call (947 a frame in the online step on main e230baa, about 1.2 us; 41 with this type). A
`BorrowedArray` is a `types.Array` in every respect (typing, indexing, layout, the data it holds) but
its data model lists no meminfo, so numba emits no count for it at all.

Safe by construction:
- it never owns anything: a view, slice or copy of one is a plain `types.Array` (`Array.copy`), counted
  as before, and it unifies with a plain array to a plain one;
- a borrowed array may become a plain one (its null meminfo makes the counts no-ops, as before), but a
  plain array never becomes a borrowed one: that cast is refused when the code is compiled, so no counted
  array can lose its counts;
- from Python (a compiled function's own wrapper: the online step's frame arrays, the calibration's call
  of `jumps.jump_step`) an argument is borrowed from the caller's object, which outlives the call (no
  meminfo made for it, which also makes the call cheaper); one returned to Python is that object, or else
  a copy of its own.
Only `online_state.kernel_type()` (and the types stage_call's tables derive from it) makes these, so
ordinary numba code never sees one.
"""
from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.core.datamodel import models
from numba.core.errors import NumbaError
from numba.core.extending import NativeValue, box, intrinsic, lower_cast, register_model, unbox
from numba.core.imputils import impl_ret_borrowed
from numba.np import numpy_support


class BorrowedArray(types.Array):
    """types.Array of data someone else keeps alive: no reference counts (see the module docstring)."""

    def __init__(self, dtype, ndim, layout, readonly=False):
        name = f"borrowed {'readonly ' if readonly else ''}array({dtype}, {ndim}d, {layout})"
        super().__init__(dtype, ndim, layout, readonly=readonly, name=name)

    def __repr__(self):
        # not types.Array's: a StructRef type's key is its name, which holds its fields' repr (a struct of
        # borrowed fields must not be the same type as one of plain fields)
        return (f"BorrowedArray({self.dtype!r}, {self.ndim}, '{self.layout}', {not self.mutable}, "
                f"aligned={self.aligned})")

    @property
    def plain(self) -> types.Array:
        """The counted array type of the same dtype, dimensions, layout and writability."""
        return types.Array(self.dtype, self.ndim, self.layout, readonly=not self.mutable)


@register_model(BorrowedArray)
class BorrowedArrayModel(models.ArrayModel):
    """numba's array struct (the same members, so every array operation works on it), minus the members
    numba visits to count references: the meminfo is never counted."""

    def traverse(self, builder):
        return []


@lower_cast(BorrowedArray, types.Array)
def _to_plain(context, builder, fromty, toty, val):
    # the same struct; a borrowed array's meminfo is null, so the counted copy's counts do nothing
    return val


@lower_cast(BorrowedArray, BorrowedArray)
def _to_borrowed_layout(context, builder, fromty, toty, val):
    return val


@lower_cast(types.Array, BorrowedArray)
def _to_borrowed(context, builder, fromty, toty, val):
    raise NumbaError(f"cannot cast {fromty} to {toty}: a counted array is never borrowed")


@unbox(BorrowedArray)
def _unbox(typ, obj, c):
    # borrowed from the caller's argument, which outlives the call: the array's struct filled from the
    # Python object with no meminfo (numba's own adaptor for code without its runtime), so no allocation
    # and no reference, where numba's unboxing makes a meminfo holding a reference and frees it after
    native = c.context.make_array(typ)(c.context, c.builder)
    adapt = cgutils.get_or_insert_function(c.builder.module, ir.FunctionType(ir.IntType(32), [c.pyapi.pyobj,
                                                                                         c.pyapi.voidptr]),
                                           "numba_adapt_ndarray")
    failed = cgutils.is_not_null(c.builder, c.builder.call(adapt, (obj, c.builder.bitcast(native._getpointer(),
                                                                                         c.pyapi.voidptr))))
    itemsize = native.itemsize.type(numpy_support.as_dtype(typ.dtype).itemsize)
    failed = c.builder.or_(failed, c.builder.icmp_unsigned("!=", native.itemsize, itemsize))
    with c.builder.if_then(failed, likely=False):
        c.pyapi.err_set_string("PyExc_TypeError", f"can't unbox a borrowed {typ} from this object")
    return NativeValue(native._getvalue(), is_error=failed)


@box(BorrowedArray)
def _box(typ, val, c):
    # numba's array boxing without its release of the value's reference (a borrowed value holds none): the
    # Python array it was unboxed from (its parent) if that still matches, else an array holding a reference
    # of its own; one that would hold none (a null meminfo, e.g. a kernel field) is copied, since the
    # borrowed data may not outlive its owner
    dtype = c.env_manager.read_const(c.env_manager.add_const(numpy_support.as_dtype(typ.dtype)))
    obj = c.pyapi.nrt_adapt_ndarray_to_python(typ.plain, val, dtype)
    native = c.context.make_array(typ)(c.context, c.builder, value=val)
    out = cgutils.alloca_once_value(c.builder, obj)
    ownerless = c.builder.and_(cgutils.is_null(c.builder, native.meminfo),
                               c.builder.icmp_unsigned("!=", obj, native.parent))
    with c.builder.if_then(c.builder.and_(ownerless, cgutils.is_not_null(c.builder, obj)), likely=False):
        copy = c.pyapi.call_method(obj, "copy", ())
        c.pyapi.decref(obj)
        c.builder.store(copy, out)
    return c.builder.load(out)


def borrowed(array_type: types.Array) -> BorrowedArray:
    """The borrowed form of a numba array type."""
    return BorrowedArray(array_type.dtype, array_type.ndim, array_type.layout, readonly=not array_type.mutable)



@intrinsic
def plain(typingctx, array):
    """The borrowed array as a plain (counted) one: for a call of a function that ordinary code calls with
    plain arrays too, so that it is compiled once (its counts of a null meminfo do nothing)."""
    if not isinstance(array, BorrowedArray):
        raise NumbaError(f"borrowed.plain: {array} is not a borrowed array")

    def codegen(context, builder, sig, args):
        return impl_ret_borrowed(context, builder, sig.return_type, args[0])
    return array.plain(array), codegen


class Borrowing:
    """A compiled function called from Python for its overload with borrowed array types (`sig`), so that
    the function the step calls is compiled once, not again for plain arrays: each argument is checked
    against its type (the wrapper itself checks only the item size), then the overload's wrapper borrows
    the arrays for the call. Compiled, or loaded from numba's cache, on first use."""

    def __init__(self, dispatcher, sig: tuple):
        self.dispatcher, self.sig = dispatcher, tuple(sig)
        self._checks = tuple(_check(t) for t in self.sig)
        self._entry = None

    def __call__(self, *args):
        if len(args) != len(self.sig):
            raise TypeError(f"{self.dispatcher.py_func.__name__}: {len(self.sig)} arguments expected, got {len(args)}")
        for k, (a, check) in enumerate(zip(args, self._checks)):
            if not check(a):
                raise TypeError(f"{self.dispatcher.py_func.__name__}: argument {k} must be {self.sig[k]}, got "
                                f"{numba.typeof(a)}")
        entry = self._entry
        if entry is None:
            self.dispatcher.compile(self.sig)
            overload = self.dispatcher.overloads[self.sig]
            if not _owned(overload.signature.return_type):
                # a view of a borrowed argument is a plain array with no owner: boxed, it would point into
                # the caller's array without keeping it alive
                raise TypeError(f"{self.dispatcher.py_func.__name__}: returns {overload.signature.return_type}, "
                                f"which may view a borrowed argument; return None, a scalar or a borrowed array")
            entry = self._entry = overload.entry_point
        return entry(*args)


def _owned(typ) -> bool:
    """Whether a value of this type, returned to Python, owns or copies what it holds (no plain array)."""
    if isinstance(typ, types.BaseTuple):
        return all(_owned(t) for t in typ)
    return isinstance(typ, BorrowedArray) or not isinstance(typ, types.Array)


def _check(typ):
    if isinstance(typ, types.Array):
        dtype, ndim, c, mutable = numpy_support.as_dtype(typ.dtype), typ.ndim, typ.layout == "C", typ.mutable
        return lambda a: (isinstance(a, np.ndarray) and a.dtype == dtype and a.ndim == ndim
                          and (a.flags.c_contiguous or not c) and (a.flags.writeable or not mutable))
    return lambda a: numba.typeof(a) == typ
