"""One BLAS thread for modarm's small dense solves.

numpy's OpenBLAS starts one thread per core and lets them spin between calls.  modarm
solves thousands of 8- to 150-coordinate systems in a row: threads gain nothing there,
and on a 2-core machine their spinning competes with the solver itself (measured: the
simulated cap opening takes ~15 % more wall time and ~35 % more CPU time with
the default threading; under load a 113-coordinate solve went from 0.3 ms to 1.7 ms).
:func:`single_threaded` sets one thread for the duration of a ``with`` block and
restores the previous number after; the CLI uses it for the whole process, and loads
numpy with one thread to begin with (``OPENBLAS_NUM_THREADS=1`` where the environment
does not set it: the pool is never started).  Without an OpenBLAS it does nothing.
"""
from __future__ import annotations

import contextlib
import ctypes
import functools
from pathlib import Path

_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_", "openblas_set_num_threads")
_GETTERS = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
            "openblas_get_num_threads64_", "openblas_get_num_threads")


def _libraries():
    """The OpenBLAS libraries numpy ships, loaded (ctypes handles)."""
    import numpy as np
    folders = [Path(np.__file__).resolve().parent.parent / "numpy.libs",
               Path(np.__file__).resolve().parent / ".dylibs"]
    for folder in folders:
        for lib in sorted(folder.glob("*openblas*")) if folder.is_dir() else ():
            try:
                yield ctypes.CDLL(str(lib))
            except OSError:
                continue


@functools.lru_cache(maxsize=1)
def _openblas():
    """(set, get) of the OpenBLAS numpy loaded, or None."""
    for handle in _libraries():
        setter = next((getattr(handle, n) for n in _SETTERS if hasattr(handle, n)), None)
        getter = next((getattr(handle, n) for n in _GETTERS if hasattr(handle, n)), None)
        if setter is not None and getter is not None:
            setter.argtypes, setter.restype = [ctypes.c_int], None
            getter.argtypes, getter.restype = [], ctypes.c_int
            return setter, getter
    return None


@functools.lru_cache(maxsize=None)
def lapack(routine: str, args: int):
    """LAPACK's ``routine`` (e.g. ``"dposv"``) from numpy's OpenBLAS, as (function,
    integer type), or None when not found (another numpy build: callers fall back to
    numpy.linalg).  ``args``: its number of arguments, each passed as a pointer;
    gfortran's hidden length of a character argument follows them (pass 1)."""
    for handle in _libraries():
        for name, int_t in ((f"scipy_{routine}_64_", ctypes.c_int64), (f"{routine}_64_", ctypes.c_int64),
                            (f"scipy_{routine}_", ctypes.c_int32), (f"{routine}_", ctypes.c_int32)):
            fn = getattr(handle, name, None)
            if fn is None:
                continue
            fn.argtypes = [ctypes.c_void_p] * args + [ctypes.c_size_t]
            fn.restype = None
            return fn, int_t
    return None


def threads() -> int | None:
    """BLAS threads now (None: no OpenBLAS found)."""
    found = _openblas()
    return None if found is None else int(found[1]())


def set_threads(n: int) -> None:
    found = _openblas()
    if found is not None:
        found[0](int(n))


@contextlib.contextmanager
def single_threaded():
    """One BLAS thread inside the block (see the module docstring)."""
    before = threads()
    if before is None or before == 1:
        yield
        return
    set_threads(1)
    try:
        yield
    finally:
        set_threads(before)


__all__ = ["single_threaded", "threads", "set_threads"]
