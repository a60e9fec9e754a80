"""MuJoCo's C functions, callable from the compiled kernels of `usvs.sim.compiled` (and, uncompiled, through ctypes).

The Python bindings cost ~0.3–0.6 µs per call (argument conversion, the GIL released, an error handler installed
around the call); a control tick makes ~7 of them. A kernel that calls MuJoCo's C functions itself makes them at the
cost of a C call: `CFunction` names one function and its argument kinds; `jitted` kernels see it as numba's
``ExternalFunction`` of that symbol in the shared library the bindings load (``libmujoco.so.*`` in the mujoco
package, loaded into LLVM's symbol table once: `load_library`), so numba's cache keeps the call by name and a later
process links it again on load. The same library, the same functions, the same floats as the bindings' calls.

What the bindings add, and a kernel does not: MuJoCo's errors (``mju_error``: e.g. its stack or arena exhausted)
become Python exceptions only inside a bindings call (they longjmp to its handler); from a kernel they reach
MuJoCo's default handler, which ends the process. A kernel calls these functions only where they cannot raise (the
caller's conditions: `usvs.sim.robot.TwistTracker`'s fused tick). MuJoCo's warnings are counters in ``mjData``, the
same either way.

Arguments: ``mjModel*`` and ``mjData*`` as the integer addresses of the bindings' objects (``MjModel._address``,
``MjData._address``, fixed for the object's life), arrays as ``array.ctypes.data``, ints as int32.

`ArrayAt` is the other half: a kernel given many arrays that stay the same from call to call takes them as one
table of (address, rows, columns) and views each again (`ArrayAt`): numba's call then unboxes one array instead of
two dozen (~30 ns each).

numba's cache of a kernel notices changes of the kernel's own file only: the declarations a kernel calls (names and
argument kinds) live in that file (`usvs.sim.compiled`), and a kernel calling MuJoCo is cached under a name tagged
with the MuJoCo version and a digest of this module (`cache_tag`): an upgraded MuJoCo or a change here compiles it
again.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
from pathlib import Path

import numpy as np

_KINDS = {"p": ctypes.c_void_p, "i": ctypes.c_int}
"""Argument kinds: p a pointer (an address, int), i a C int."""


@functools.cache
def library_path() -> Path | None:
    """The MuJoCo shared library the bindings load (``libmujoco.so.*`` beside the mujoco package), None if absent
    (e.g. another platform's name: the callers then keep the bindings)."""
    import mujoco  # (here: an imaging-only import of `usvs.sim.compiled` need not load MuJoCo)

    found = sorted(Path(mujoco.__file__).parent.glob("libmujoco.so.*"))
    return found[0] if len(found) == 1 else None


@functools.cache
def cache_tag() -> str:
    """A suffix for the qualified name of a kernel that calls MuJoCo (numba keeps one cache entry per name): the
    MuJoCo version and a digest of this module's source, so that an upgraded MuJoCo or a change of the mechanics
    here compiles the kernel again instead of loading machine code made for the other one."""
    import mujoco

    digest = hashlib.blake2b(Path(__file__).read_bytes(), digest_size=4).hexdigest()
    return f"__mujoco_{mujoco.__version__.replace('.', '_')}_{digest}"


def global_addresses(names: tuple[str, ...]) -> np.ndarray:
    """(k,) int64: the addresses of MuJoCo's global variables `names` (its callbacks and user handlers, function
    pointers) in the loaded library: a kernel reads their values there (`ArrayAt`)."""
    library = load_library()
    return np.array([ctypes.addressof(ctypes.c_void_p.in_dll(library, name)) for name in names], np.int64)


def global_values(addresses: np.ndarray) -> np.ndarray:
    """(k,) int64: the words at `addresses` now (`global_addresses`; 0 for a null pointer)."""
    return np.array([ctypes.c_int64.from_address(int(a)).value for a in addresses], np.int64)


@functools.cache
def load_library() -> ctypes.CDLL:
    """The library loaded into LLVM's symbol table (numba's calls by name resolve there) and as a ctypes library."""
    import llvmlite.binding

    path = library_path()
    if path is None:
        raise RuntimeError("no single libmujoco.so.* beside the mujoco package")
    llvmlite.binding.load_library_permanently(str(path))
    return ctypes.CDLL(str(path))


class CFunction:
    """One MuJoCo C function returning void, by name and argument kinds (a string of `_KINDS` letters): a kernel
    calls it as any function (compiled: `external`, numba's ``ExternalFunction``; plain: through ctypes)."""

    def __init__(self, name: str, kinds: str) -> None:
        self.name, self.kinds = name, kinds

    def external(self):
        """numba's ``ExternalFunction`` of this symbol (the library loaded first), for `usvs.sim.compiled.jitted`."""
        from numba import types

        load_library()
        kinds = {"p": types.intp, "i": types.int32}
        return types.ExternalFunction(self.name, types.void(*(kinds[k] for k in self.kinds)))

    @functools.cached_property
    def _ctypes_function(self):
        function = getattr(load_library(), self.name)
        function.argtypes, function.restype = [_KINDS[k] for k in self.kinds], None
        return function

    def __call__(self, *args: int) -> None:
        self._ctypes_function(*(int(arg) for arg in args))


class ArrayAt:
    """``array_at(address, rows, columns)``: the C-ordered (rows, columns) array of this dtype at an address (int),
    a view (nothing copied; the caller keeps the memory alive: MjData's arrays, or arrays it holds). Compiled
    (`external`): numba's ``carray`` of the address cast to a pointer; plain: numpy's view through ctypes."""

    def __init__(self, dtype: str) -> None:
        self.dtype = np.dtype(dtype)

    def external(self):
        """The view as a numba function (an intrinsic casting the int to a pointer, then ``numba.carray``)."""
        return _numba_array_at(self.dtype.name)

    def __call__(self, address: int, rows: int, columns: int) -> np.ndarray:
        rows, columns = int(rows), int(columns)
        buffer = (ctypes.c_char * (rows * columns * self.dtype.itemsize)).from_address(int(address))
        return np.frombuffer(buffer, self.dtype).reshape(rows, columns)


@functools.cache
def _numba_array_at(dtype: str):
    """`ArrayAt`'s compiled view for dtype (a numpy dtype name)."""
    import numba
    from numba.core import cgutils, types
    from numba.extending import intrinsic

    @intrinsic
    def pointer(typingctx, address):
        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], cgutils.voidptr_t)
        return types.voidptr(types.int64), codegen

    np_dtype = np.dtype(dtype)

    @numba.njit(inline="always")
    def array_at(address, rows, columns):
        return numba.carray(pointer(address), (rows, columns), np_dtype)

    return array_at
