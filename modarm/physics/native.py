"""The native arm kernel: an arm's evaluation and Newton iteration in C (``native.c``).

An arm's energy is the sum of compiled pieces (:mod:`modarm.physics.arm`).  In Python
an evaluation costs ~3× its compiled calls (the gather, a call per piece, the gates and
the scatter: ~40 µs around ~15 µs of compiled code on the C3 cap opener), and a Newton
solve adds the direction, the step limit and the line search around each.  The kernel
does the same operations in C on the same arrays, calling each piece's compiled code
through CasADi's C API (the shared objects :func:`~modarm.physics.compiled.compiled`
already made).  ``native.c`` is compiled once per machine; it is not specific to an arm.

Used for every arm whose pieces are all compiled and that has no strut-pair set (the
C3 family); otherwise, with ``MODARM_NATIVE=0``, without a compiler or with
``MODARM_JIT=0``, the Python evaluation runs (the same numbers to rounding: a few units
in the last place, tested).  Where Newton's direction needs the Hessian's eigenvalues
(H singular or not positive definite) the kernel hands the state back to
:func:`~modarm.physics.newton.newton`, which continues in Python from there.

This module defines no CasADi graph: it is left out of the physics digest that keys the
compiled Functions (editing it recompiles only ``native.c``, nothing else).
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from .blas import lapack
from .compiled import CFLAGS, _compile_lock, _jit_enabled, cache_dir, library_of

_SOURCE = Path(__file__).with_name("native.c")

#: the kernel's result codes (native.c)
CONVERGED, LINE_SEARCH_FAILED, NO_CONVERGENCE, DIRECTION_IN_PYTHON = 0, 1, 2, 3

_P = ctypes.c_void_p
_I = ctypes.c_int64
_D = ctypes.c_double


class _Asm(ctypes.Structure):
    _fields_ = [("n", _I), ("n_sel", _I), ("sel_rows", _P), ("sel_cols", _P),
                ("n_rest", _I), ("rest_rows", _P), ("rest_const", _P), ("rest_acc", _P),
                ("n_terms", _I), ("term_slot", _P), ("term_cols", _P), ("term_coef", _P),
                ("Q", _P), ("n_calls", _I), ("calls", _P), ("n_gate_calls", _I),
                ("gate_calls", _P), ("n_gated", _I), ("gated_piece", _P), ("gated_value", _P),
                ("gated_calls", _P), ("n_pieces", _I), ("U_pieces", _P),
                ("g_from", _P), ("g_to", _P), ("g_w", _P), ("g_seg", _P),
                ("h_from", _P), ("h_to", _P), ("h_w", _P), ("h_seg", _P),
                ("G_pieces", _P), ("H_pieces", _P), ("U", _P), ("G", _P), ("H", _P),
                ("active", _P), ("n_active", _I), ("evaluations", _I)]


class _Newton(ctypes.Structure):
    _fields_ = [("s", _P), ("ss", _P), ("stop", _D), ("max_iter", _I), ("step_limit", _D),
                ("chol_min", _I), ("gesv", _P), ("posv", _P), ("lapack64", _I),
                ("xt", _P), ("dz", _P), ("dx", _P), ("gs", _P), ("A", _P), ("ipiv", _P),
                ("x", _P), ("U", _P), ("g", _P), ("H", _P),
                ("code", _I), ("iterations", _I), ("gmax", _D)]


def enabled() -> bool:
    return os.environ.get("MODARM_NATIVE", "1") != "0" and _jit_enabled() is not None


@functools.lru_cache(maxsize=1)
def kernel() -> ctypes.CDLL | None:
    """``native.c`` compiled (once per machine, cached beside the compiled Functions) and
    loaded, or None without a compiler or when the compilation fails."""
    cc = _jit_enabled()
    if cc is None:
        return None
    try:
        source = _SOURCE.read_bytes()
    except OSError:                    # not installed with its package data
        return None
    key = hashlib.sha256(source + " ".join(CFLAGS).encode() + cc.encode()).hexdigest()[:24]
    folder = cache_dir()
    lib = folder / f"modarm_native_{key}.so"
    try:
        if not lib.exists():
            folder.mkdir(parents=True, exist_ok=True)
            with _compile_lock(folder, lib.name) as _:
                if not lib.exists():
                    with tempfile.TemporaryDirectory(dir=folder) as tmp:
                        out = Path(tmp) / lib.name
                        subprocess.run([cc, *CFLAGS, str(_SOURCE), "-o", str(out), "-lm"],
                                       check=True, capture_output=True, timeout=300)
                        os.replace(out, lib)
        k = ctypes.CDLL(str(lib))
    except (OSError, subprocess.SubprocessError):
        return None
    k.modarm_asm_eval.argtypes = [_P, _P]
    k.modarm_newton.argtypes = [_P, _P]
    return k


@functools.lru_cache(maxsize=None)
def _library(path: str) -> ctypes.CDLL:
    return ctypes.CDLL(path)


class _Call:
    """One compiled Function's call through CasADi's C API: the 5 pointers native.c's
    ``call5`` takes (function, arg, res, iw, w), with the arrays behind them kept."""

    def __init__(self, fn, inputs: list[np.ndarray], outputs: list[np.ndarray | None]):
        path = library_of(fn)
        if path is None:
            raise _Unavailable(f"{fn.name()} is not compiled")
        lib, name = _library(path), fn.name()
        for what in ("casadi_int_size", "casadi_real_size"):
            size = getattr(lib, f"{name}_{what}")
            size.restype = ctypes.c_int
            if size() != 8:
                raise _Unavailable(f"{name}: {what} {size()}")
        work = getattr(lib, f"{name}_work")
        sizes = [ctypes.c_longlong(0) for _ in range(4)]
        work.argtypes = [ctypes.POINTER(ctypes.c_longlong)] * 4
        if work(*sizes) != 0:
            raise _Unavailable(f"{name}: no work sizes")
        n_arg, n_res, n_iw, n_w = (max(1, int(s.value)) for s in sizes)
        self.arg = (ctypes.c_void_p * n_arg)()
        self.res = (ctypes.c_void_p * n_res)()
        for k, a in enumerate(inputs):
            self.arg[k] = a.ctypes.data
        for k, r in enumerate(outputs):
            self.res[k] = None if r is None else r.ctypes.data
        self.iw = np.zeros(n_iw, np.int64)
        self.w = np.zeros(n_w)
        self.keep = (inputs, outputs)
        self.pointers = [ctypes.cast(getattr(lib, name), ctypes.c_void_p).value,
                         ctypes.addressof(self.arg), ctypes.addressof(self.res),
                         self.iw.ctypes.data, self.w.ctypes.data]


class _Unavailable(Exception):
    pass


def _i64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.int64)


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


class NativeAssembly:
    """An :class:`~modarm.physics.arm.Assembly` evaluated (and solved) by ``native.c``,
    writing into the assembly's own arrays (its pieces' q, U, gradients and Hessians),
    so that what reads them (which gated pieces are in contact) reads the same."""

    def __init__(self, asm, lib: ctypes.CDLL):
        self.asm, self.lib = asm, lib
        n = asm.n
        keep = self._keep = []

        def arr(a):
            keep.append(a)
            return a.ctypes.data if a.size else None

        gather = asm._coords
        calls, gate_calls, gated_calls, gated_piece, gated_value = [], [], [], [], []
        offsets, sizes, p_off = asm._offsets, asm._sizes, asm._p_off
        views = {}

        def piece_call(k):
            pc, o, s = asm.pieces[k], int(offsets[k]), sizes[k]
            h0 = int(asm._h_base[k])
            outs = [asm.U[k:k + 1], asm.G[o:o + s], asm._H_all[h0:h0 + s * s]]
            if pc.fgh.n_out() > 3:
                outs.append(asm._aux[k])
            return _Call(pc.fgh, [asm.Q[o:o + s], asm._P[p_off[k]:p_off[k + 1]]], outs)

        gate_of = {g[0]: g for g in asm._gates}
        for k, pc in enumerate(asm.pieces):
            if pc.gate is None:
                calls.append(piece_call(k))
        for g in asm._gates:
            k, gate = g[0], g[1]
            if not isinstance(gate, np.ndarray):      # a distance-test Function (Buffered)
                o, s = int(offsets[k]), sizes[k]
                out = gate.outputs[0]
                gate_calls.append(_Call(gate.fn, [asm.Q[o:o + s], asm._P[p_off[k]:p_off[k + 1]]],
                                        [out] + [None] * (gate.fn.n_out() - 1)))
                views[k] = out
            else:
                views[k] = gate
        for j, (k, value, _call) in enumerate(asm._gate_plan):
            gated_calls.append(piece_call(k))
            gated_piece.append(k)
            gated_value.append(views[k].ctypes.data)
        del gate_of
        self._calls = calls + gate_calls + gated_calls       # kept alive

        def table(cs):
            t = np.array([p for c in cs for p in c.pointers], np.uint64).reshape(-1)
            return arr(t) if len(cs) else None

        base = (asm._rows, asm._cols, asm._coef, asm._h_sel, asm._h_to, asm._h_w)
        parts = [base] + list(asm._gate_scatter)
        g_seg = _i64(np.concatenate([[0], np.cumsum([len(p[0]) for p in parts])]))
        h_seg = _i64(np.concatenate([[0], np.cumsum([len(p[3]) for p in parts])]))
        cat = lambda i, conv: conv(np.concatenate([p[i] for p in parts]))  # noqa: E731
        self.U = np.zeros(1)
        self.G = np.zeros(n)
        self.H = np.zeros((n, n))
        self.x = np.zeros(n)
        self._active = np.zeros(max(1, len(gated_calls)), np.int64)
        s = self.s = _Asm()
        s.n = n
        s.n_sel, s.sel_rows, s.sel_cols = len(gather._sel_rows), arr(_i64(gather._sel_rows)), arr(_i64(gather._sel_cols))
        s.n_rest = len(gather._rest) if not gather.selection else 0
        s.rest_rows, s.rest_const = arr(_i64(gather._rest)), arr(_f64(gather._rest_const))
        s.rest_acc = arr(np.zeros(max(1, len(gather._rest))))
        s.n_terms = len(gather._rest_slot)
        s.term_slot, s.term_cols = arr(_i64(gather._rest_slot)), arr(_i64(gather._rest_cols))
        s.term_coef = arr(_f64(gather._rest_coef))
        s.Q = asm.Q.ctypes.data
        s.n_calls, s.calls = len(calls), table(calls)
        s.n_gate_calls, s.gate_calls = len(gate_calls), table(gate_calls)
        s.n_gated, s.gated_piece = len(gated_calls), arr(_i64(gated_piece))
        s.gated_value = arr(np.array(gated_value, np.uint64))
        s.gated_calls = table(gated_calls)
        s.n_pieces, s.U_pieces = len(asm.pieces), asm.U.ctypes.data
        s.g_from, s.g_to, s.g_w = arr(cat(0, _i64)), arr(cat(1, _i64)), arr(cat(2, _f64))
        s.g_seg = arr(g_seg)
        s.h_from, s.h_to, s.h_w = arr(cat(3, _i64)), arr(cat(4, _i64)), arr(cat(5, _f64))
        s.h_seg = arr(h_seg)
        s.G_pieces, s.H_pieces = asm.G.ctypes.data, asm._H_all.ctypes.data
        s.U, s.G, s.H = self.U.ctypes.data, self.G.ctypes.data, self.H.ctypes.data
        s.active = self._active.ctypes.data
        self._ps = ctypes.addressof(s)
        self._px = self.x.ctypes.data
        # Newton's work space and state
        w = self.w = _Newton()
        self._nw = {k: np.zeros(n) for k in ("xt", "dz", "dx", "gs", "s", "g", "xs")}
        self._nw["A"], self._nw["ss"], self._nw["H"] = np.zeros(n * n), np.zeros(n * n), np.zeros((n, n))
        self._nw["ipiv"] = np.zeros(n, np.int64)
        self._nw["U"] = np.zeros(1)
        for k in ("xt", "dz", "dx", "gs", "A", "ipiv", "s", "ss", "g", "H", "U"):
            setattr(w, k, self._nw[k].ctypes.data)
        w.x = self._nw["xs"].ctypes.data
        gesv, posv = lapack("dgesv", 8), lapack("dposv", 8)
        if gesv is None:
            raise _Unavailable("no LAPACK dgesv")
        w.gesv = ctypes.cast(gesv[0], ctypes.c_void_p).value
        w.posv = None if posv is None else ctypes.cast(posv[0], ctypes.c_void_p).value
        w.lapack64 = 1 if gesv[1] is ctypes.c_int64 else 0
        if posv is not None and (posv[1] is ctypes.c_int64) != bool(w.lapack64):
            w.posv = None
        self._pw = ctypes.addressof(w)
        self._scale_of = None

    @property
    def active(self) -> tuple[int, ...]:
        """The gated pieces (indices into the gate plan) evaluated at the last call."""
        return tuple(self._active[:self.s.n_active].tolist())

    def __call__(self, x, p):
        """(U, ∇U, ∇²U) at (x, p), as :meth:`Assembly.evaluate_python`."""
        asm = self.asm
        asm.set_params(p)
        self.x[:] = x
        self.lib.modarm_asm_eval(self._ps, self._px)
        asm.calls += 1
        return float(self.U[0]), self.G.copy(), self.H.copy()

    def newton(self, x0, p, max_iter: int, stop: float, s: np.ndarray, ss: np.ndarray,
               step_limit: float, chol_min: int):
        """Newton's iteration of :func:`~modarm.physics.newton._newton` from ``x0``:
        (code, iterations, gmax, x, U, g, H)."""
        asm, w, nw = self.asm, self.w, self._nw
        asm.set_params(p)
        if self._scale_of is not s:
            nw["s"][:] = s
            nw["ss"][:] = np.ravel(ss)
            self._scale_of = s
        nw["xs"][:] = x0
        w.stop, w.max_iter, w.step_limit, w.chol_min = stop, max_iter, step_limit, chol_min
        before = self.s.evaluations
        self.lib.modarm_newton(self._ps, self._pw)
        asm.calls += self.s.evaluations - before
        return (int(w.code), int(w.iterations), float(w.gmax), nw["xs"].copy(),
                float(nw["U"][0]), nw["g"].copy(), nw["H"].copy())


def native_assembly(asm) -> NativeAssembly | None:
    """The kernel for ``asm``, or None where it does not apply (strut-pair sets, a piece
    not compiled, no compiler, ``MODARM_NATIVE=0``)."""
    if not enabled() or asm.pair_sets:
        return None
    lib = kernel()
    if lib is None:
        return None
    try:
        return NativeAssembly(asm, lib)
    except _Unavailable:
        return None


__all__ = ["NativeAssembly", "native_assembly", "kernel", "enabled"]
