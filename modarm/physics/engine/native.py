"""The native arm kernel: an arm's evaluation, Newton iteration and dynamic step in C
(``native.c``).

An arm's energy is the sum of compiled pieces (:mod:`modarm.physics.assembly`).  In Python
an evaluation of the C3 cap opener cost about twice its compiled code's time (the
gather, a call per piece, the contact gates, the scatter; measured with the modules'
strut contact on), and a Newton solve added the direction, the step limit and the line
search around each.  The kernel does the same operations in C on the same arrays,
calling each piece's compiled code through CasADi's C API (the shared objects
:func:`~modarm.physics.engine.compiled` already made), about a quarter less a call.
``native.c`` is compiled once per machine; it is not specific to an arm.

Used for every arm whose pieces are all compiled, C3 and 3D (the 3D arm's strut-pair
set and its unit-direction retract included), for a module alone (the study's lock-step
rows) and for the dynamic step where the geometry is compiled; otherwise, with
``MODARM_NATIVE=0``, without a compiler or with ``MODARM_JIT=0``, the Python path runs
(the same numbers to rounding: a few units in the last place, tests/test_native.py).
Where Newton's direction needs the Hessian's eigenvalues (H singular or not positive
definite) the kernel hands the state back to :func:`~modarm.physics.newton.newton`,
which continues in Python from there.

This module defines no CasADi graph: it is left out of the physics digest that keys the
compiled Functions (editing it recompiles only ``native.c``, nothing else).
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import re
import tempfile
from pathlib import Path

import numpy as np

from .arrays import unique
from .blas import lapack
from .build import KERNEL_CFLAGS, compile_lock, compiler, gcc, install, verified
from .cache import library_of, load_verified
from .options import EngineOptions, resolve
from .protocol import (DynamicCode, DynamicStep, NewtonCode, NewtonRun, NewtonSettings, StepAttempt,
                       StepSettings)
from .python import PythonDynamics, PythonEngine, iterate, secant_guess

_SOURCE = Path(__file__).with_name("native.c")
_HEADER = Path(__file__).with_name("native.h")

_P = ctypes.c_void_p
_I = ctypes.c_int64
_D = ctypes.c_double


def kernel_source() -> str:
    """``native.c`` with ``native.h`` written in place of its ``#include``: one
    translation unit, compiled anywhere (the cache, the background worker)."""
    return _SOURCE.read_text().replace('#include "native.h"', _HEADER.read_text(), 1)


def struct_lists(header: str | None = None) -> dict[str, list[tuple[str, str, str | None]]]:
    """Each struct of ``native.h`` (by its C name) as its fields in order, ``(kind, name,
    type)``: kind ``I``, ``D``, ``P`` or ``S`` (a struct: ``type`` names it)."""
    text = _HEADER.read_text() if header is None else header
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S).replace("\\\n", " ")
    macros = dict(re.findall(r"#define\s+(\w+)\(F_I, F_D, F_P, F_S\)\s+(.*)", text))
    table = re.search(r"#define\s+MODARM_STRUCTS\(X\)\s+(.*)", text).group(1)
    out = {}
    for c_name, macro in re.findall(r"X\((\w+),\s*(\w+)\)", table):
        fields = []
        for kind, args in re.findall(r"\bF_([IDPS])\(([^()]*)\)", macros[macro]):
            parts = [a.strip() for a in args.split(",")]
            fields.append((kind, parts[-1], parts[0] if len(parts) == 2 else None))
        out[c_name] = fields
    return out


def _ctypes_structs() -> dict[str, type]:
    """A ctypes Structure per struct of ``native.h``, generated from its field lists."""
    kinds = {"I": _I, "D": _D, "P": _P}
    made: dict[str, type] = {}
    for c_name, fields in struct_lists().items():
        made[c_name] = type(c_name, (ctypes.Structure,), {"__slots__": (), "_fields_": [
            (name, made[ctype] if kind == "S" else kinds[kind]) for kind, name, ctype in fields]})
    return made


_STRUCTS = _ctypes_structs()
_Asm, _Newton, _Follow, _Parts, _Dyn = (_STRUCTS[k] for k in ("asm_t", "newton_t", "follow_t",
                                                               "dyn_parts_t", "dyn_t"))


def check_layout(lib: ctypes.CDLL) -> list[str]:
    """Where the loaded kernel's structs differ from the ctypes mirrors: their field
    names in order (``modarm_fields``), the struct's size and each field's offset
    (``modarm_layout``); empty when they agree."""
    layout, fields = getattr(lib, "modarm_layout", None), getattr(lib, "modarm_fields", None)
    if layout is None or fields is None:
        return ["the kernel exports no layout"]
    layout.argtypes, layout.restype = [_I, _P, _I], _I
    fields.argtypes, fields.restype = [_I], ctypes.c_char_p
    problems = []
    for k, (c_name, cls) in enumerate(_STRUCTS.items()):
        names = [name for name, _ in cls._fields_]
        c_names = (fields(k) or b"").decode().rstrip(",").split(",")
        if c_names != names:
            problems.append(f"{c_name}: C fields {c_names} against ctypes {names}")
            continue
        want = [ctypes.sizeof(cls)] + [getattr(cls, name).offset for name in names]
        got = np.zeros(len(want) + 8, np.int64)
        n = layout(k, got.ctypes.data, len(got))
        if n != len(want) or got[:n].tolist() != want:
            problems.append(f"{c_name}: C {got[:max(n, 0)].tolist()} against ctypes {want}")
    return problems


def enabled(engine: EngineOptions | None = None) -> bool:
    """Whether ``engine`` (None: the process's defaults) lets the native kernel run."""
    options = resolve(engine)
    return options.native and compiler(options) is not None


def kernel(engine: EngineOptions | None = None) -> ctypes.CDLL | None:
    """``native.c`` compiled (once per machine, cached beside the compiled Functions,
    verified before it is loaded) and loaded, or None: no compiler, a failed
    compilation, or not compiled yet (the policy ``background`` queues it for the
    next run and this one runs the Python engine)."""
    options = resolve(engine)
    return _kernel(options.jit_dir, options.compile, compiler(options), options)


@functools.lru_cache(maxsize=4)
def _kernel(jit: Path, policy: str, cc: str | None, options: EngineOptions) -> ctypes.CDLL | None:
    if cc is None:
        return None
    try:
        source = kernel_source()
    except OSError:                    # not installed with its package data
        return None
    key = hashlib.sha256((source + " ".join(KERNEL_CFLAGS) + cc).encode()).hexdigest()[:24]
    lib = jit / f"modarm_native_{key}.so"
    if not verified(lib):
        if verified(lib) is False:
            load_verified("modarm_native", lib)     # says so, and removes the damaged file
        if policy == "background":
            from .queue import enqueue_source
            enqueue_source(source, lib, options)
            return None
        try:
            jit.mkdir(parents=True, exist_ok=True)
            with compile_lock(jit, lib.name):
                if not verified(lib):
                    with tempfile.TemporaryDirectory(dir=jit, prefix=".build-") as tmp:
                        src = Path(tmp) / "native.c"
                        src.write_text(source)
                        out = Path(tmp) / lib.name
                        gcc(cc, src, out, timeout=300, flags=KERNEL_CFLAGS)
                        install(out, lib)
        except OSError:
            return None
    try:
        k = ctypes.CDLL(str(lib))
    except OSError:
        return None
    if check_layout(k):                # a kernel built from another native.h: not used
        return None
    k.modarm_asm_eval.argtypes = [_P, _P]
    k.modarm_newton.argtypes = [_P, _P]
    k.modarm_follow_first.argtypes = [_P, _P, _P]
    k.modarm_dyn_step.argtypes = [_P, _P]
    for name in ("modarm_positive_definite", "modarm_direction"):
        getattr(k, name).argtypes, getattr(k, name).restype = [_P, _I], _I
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
        try:
            lib, name = _library(path), fn.name()
        except OSError as exc:
            raise _Unavailable(str(exc)) from None
        for what in ("casadi_int_size", "casadi_real_size", "work"):
            if not hasattr(lib, f"{name}_{what}"):     # another CasADi's generated code
                raise _Unavailable(f"{name}: no {what}")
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


def _set_gather(s: "_Asm", prefix: str, g, arr) -> None:
    """The fields ``prefix + n_sel ... term_coef`` of ``s`` from arm.py's ``_Gather``
    ``g`` (selected rows copied, the others summed: native.c's ``gather``)."""
    rest = len(g._rest) if not g.selection else 0
    for name, value in (("n_sel", len(g._sel_rows)), ("sel_rows", arr(_i64(g._sel_rows))),
                        ("sel_cols", arr(_i64(g._sel_cols))), ("n_rest", rest),
                        ("rest_rows", arr(_i64(g._rest))), ("rest_const", arr(_f64(g._rest_const))),
                        ("rest_acc", arr(np.zeros(max(1, len(g._rest))))),
                        ("n_terms", len(g._rest_slot)), ("term_slot", arr(_i64(g._rest_slot))),
                        ("term_cols", arr(_i64(g._rest_cols))), ("term_coef", arr(_f64(g._rest_coef)))):
        setattr(s, prefix + name, value)


def _newton_space(n: int) -> tuple["_Newton", dict]:
    """A Newton iteration's settings struct for ``n`` coordinates, with its work arrays
    (by name) and LAPACK's routines set."""
    w = _Newton()
    nw = {k: np.zeros(n) for k in ("xt", "dz", "dx", "gs", "s", "g", "xs", "pv")}
    nw["A"], nw["ss"], nw["H"] = np.zeros(n * n), np.zeros(n * n), np.zeros((n, n))
    nw["ss_l2"] = np.zeros(n * n)
    nw["ipiv"] = np.zeros(n, np.int64)
    nw["U"] = np.zeros(1)
    for k in ("xt", "dz", "dx", "gs", "A", "ipiv", "s", "ss", "g", "H", "U", "pv"):
        setattr(w, k, nw[k].ctypes.data)
    w.n_prof, w.prof_used = 0, -1
    w.x = nw["xs"].ctypes.data
    gesv, posv = lapack("dgesv", 8), lapack("dposv", 8)
    if gesv is None:
        raise _Unavailable("no LAPACK dgesv")
    w.gesv = ctypes.cast(gesv[0], ctypes.c_void_p).value
    w.posv = None if posv is None else ctypes.cast(posv[0], ctypes.c_void_p).value
    w.lapack64 = 1 if gesv[1] is ctypes.c_int64 else 0
    if posv is not None and (posv[1] is ctypes.c_int64) != bool(w.lapack64):
        w.posv = None
    potrf = lapack("dpotrf", 5)
    w.potrf = (ctypes.cast(potrf[0], ctypes.c_void_p).value
               if potrf is not None and (potrf[1] is ctypes.c_int64) == bool(w.lapack64) else None)
    gbsv = lapack("dgbsv", 10)
    w.gbsv = (ctypes.cast(gbsv[0], ctypes.c_void_p).value
              if gbsv is not None and (gbsv[1] is ctypes.c_int64) == bool(w.lapack64) else None)
    return w, nw


def _set_profiles(w: "_Newton", nw: dict, structure, n: int) -> None:
    """The envelope profiles of ``structure`` (:class:`~modarm.physics.engine.banded.Envelope`,
    or None: the dense factorisations) in the Newton struct ``w``, their arrays kept in
    ``nw``."""
    profiles = () if structure is None else structure.profiles
    w.n_prof = len(profiles)
    if not profiles:
        return
    nw["prof_perm"] = _i64(np.concatenate([p.perm for p in profiles]))
    nw["prof_first"] = _i64(np.concatenate([p.first for p in profiles]))
    nw["prof_zero_seg"] = _i64(np.concatenate([[0], np.cumsum([len(p.zero) for p in profiles])]))
    nw["prof_zero"] = _i64(np.concatenate([p.zero for p in profiles] + [np.zeros(1, np.int64)]))
    # the band LU's half-width per profile and its storage ((3 kd + 1) x n, the widest)
    nw["prof_kd"] = _i64([p.band for p in profiles])
    nw["AB"] = np.zeros(max((3 * p.band + 1) * n for p in profiles))
    for k in ("prof_perm", "prof_first", "prof_zero_seg", "prof_zero", "prof_kd", "AB"):
        setattr(w, k, nw[k].ctypes.data)


class NativeAssembly:
    """An :class:`~modarm.physics.assembly.Assembly` evaluated (and solved) by ``native.c``,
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
        _set_gather(s, "", gather, arr)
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
        self._pairs = None
        if asm.pair_sets:
            self._init_pairs(asm.pair_sets[0], arr)
        # the entries of H anything writes: cleared and copied alone (self.H, the Newton
        # spaces' H and a first attempt's Hs start as zeros and stay so elsewhere)
        targets = [cat(4, _i64)] + ([np.concatenate([p[4] for p in self._pairs._scatter])]
                                    if self._pairs is not None and self._pairs.k else [])
        self._hpat = _i64(unique(np.concatenate(targets))) if n else np.zeros(0, np.int64)
        s.n_hpat, s.hpat = len(self._hpat), arr(self._hpat)
        self._ps = ctypes.addressof(s)
        self._px = self.x.ctypes.data
        # Newton's work space and state
        self.w, self._nw = _newton_space(n)
        self._pw = ctypes.addressof(self.w)
        self._scale_of = self._ss_l2_of = self._dirs_of = self._structure_of = None
        self._dirs = np.zeros(0, np.int64)

    def _init_pairs(self, ev, arr) -> None:
        """The strut-pair set ``ev`` (arm.py's _PairSetEvaluator) in the kernel."""
        s, k = self.s, ev.k
        if not k:
            return
        s.n_pairs = k
        _set_gather(s, "pz_", ev._gather, arr)
        width = ev.width
        Z, lengths, D = np.zeros(12 * width), np.zeros(2 * width), np.zeros(width)
        lengths.reshape(width, 2)[:k] = ev.ps.lengths
        dist = _Call(ev._dist.fn, [Z, lengths], [D])
        pz, pp, pU, pg, pH = np.zeros(12), np.zeros(4), np.zeros(1), np.zeros(12), np.zeros(144)
        pair = _Call(ev.pair_fgh, [pz, pp], [pU, pg, pH])
        self._calls += [dist, pair]
        s.Z, s.D, s.lengths = arr(Z), arr(D), arr(_f64(ev.ps.lengths.reshape(-1)))
        s.dist_call = arr(np.array(dist.pointers, np.uint64))
        s.pair_call = arr(np.array(pair.pointers, np.uint64))
        s.pz, s.pp, s.pU, s.pg, s.pH = arr(pz), arr(pp), arr(pU), arr(pg), arr(pH)
        self._contact = np.zeros(2)
        s.contact = arr(self._contact)
        parts = ev._scatter        # per pair: (r, c, w, h_from, h_to, h_w)
        s.pg_seg = arr(_i64(np.concatenate([[0], np.cumsum([len(p[0]) for p in parts])])))
        s.pg_from = arr(_i64(np.concatenate([p[0] for p in parts])))
        s.pg_to = arr(_i64(np.concatenate([p[1] for p in parts])))
        s.pg_w = arr(_f64(np.concatenate([p[2] for p in parts])))
        s.ph_seg = arr(_i64(np.concatenate([[0], np.cumsum([len(p[3]) for p in parts])])))
        s.ph_from = arr(_i64(np.concatenate([p[3] for p in parts])))
        s.ph_to = arr(_i64(np.concatenate([p[4] for p in parts])))
        s.ph_w = arr(_f64(np.concatenate([p[5] for p in parts])))
        self._pair_active = np.zeros(k, np.int64)
        s.pair_active = arr(self._pair_active)
        self._pairs = ev

    def _set_params(self, p) -> None:
        self.asm.set_params(p)
        ev = self._pairs
        if ev is not None:
            self._contact[:] = ev.P @ p + ev.Pc

    def _pairs_done(self) -> None:
        """The pair set's ``last_active`` as its own evaluation leaves it (read by the
        inverse problem's third derivatives)."""
        self._pairs.last_active = self._pair_active[:self.s.n_pair_active].tolist()

    @property
    def active(self) -> tuple[int, ...]:
        """The gated pieces (indices into the gate plan) evaluated at the last call."""
        return tuple(self._active[:self.s.n_active].tolist())

    def __call__(self, x, p):
        """(U, ∇U, ∇²U) at (x, p), as :meth:`Assembly.evaluate_python`."""
        asm = self.asm
        self._set_params(p)
        self.x[:] = x
        self.lib.modarm_asm_eval(self._ps, self._px)
        asm.calls += 1
        if self._pairs is not None:
            self._pairs_done()
        return float(self.U[0]), self.G.copy(), self.H.copy()

    def newton(self, x0, p, settings: NewtonSettings) -> NewtonRun:
        """Newton's iteration of :func:`~modarm.physics.engine.python.iterate` from
        ``x0`` in C.  With ``settings.ss_l2`` a converged answer's scaled Hessian is
        tested for definiteness as the solver would test it; ``settings.directions``:
        coordinate triples scaled to unit length at every trial point.  The code
        ``DIRECTION_IN_PYTHON`` hands an iterate back where the direction needs the
        Hessian's eigenvalues (:class:`NativeEngine` continues it in Python)."""
        asm, w, nw = self.asm, self.w, self._nw
        self._set_params(p)
        directions = settings.directions
        if directions is None:
            w.n_dirs = 0
        elif self._dirs_of is not directions:
            self._dirs = _i64(np.asarray(directions).reshape(-1))
            w.n_dirs, w.dirs = len(self._dirs) // 3, self._dirs.ctypes.data
            self._dirs_of = directions
        else:
            w.n_dirs = len(self._dirs) // 3
        if self._structure_of is not settings.structure:
            _set_profiles(w, nw, settings.structure, asm.n)
            self._structure_of = settings.structure
        if self._scale_of is not settings.s:
            nw["s"][:] = settings.s
            nw["ss"][:] = np.ravel(settings.ss)
            self._scale_of = settings.s
        ss_l2 = settings.ss_l2
        if ss_l2 is None:
            w.ss_l2 = None
        else:
            if self._ss_l2_of is not ss_l2:
                nw["ss_l2"][:] = np.ravel(ss_l2)
                self._ss_l2_of = ss_l2
            w.ss_l2 = nw["ss_l2"].ctypes.data
            w.pd_tol = settings.pd_tol
        nw["xs"][:] = x0
        w.stop, w.max_iter = settings.stop, settings.max_iter
        w.step_limit, w.chol_min = settings.step_limit, settings.cholesky_min
        before = self.s.evaluations
        self.lib.modarm_newton(self._ps, self._pw)
        asm.calls += self.s.evaluations - before
        if self._pairs is not None:
            self._pairs_done()
        pd = w.pd
        return NewtonRun(NewtonCode(w.code), int(w.iterations), float(w.gmax), nw["xs"].copy(),
                         float(nw["U"][0]), nw["g"].copy(), nw["H"].copy(),
                         None if pd < 0 else pd == 1)


class NativeFactor:
    """``native.c``'s two factorisations of a given matrix, alone: the stability test
    (Cholesky of Hs − ε·I) and Newton's scaled direction, dense or on the envelope
    ``structure`` (:class:`~modarm.physics.engine.banded.Envelope`) as the kernel's
    Newton iteration makes them (tests hold them to the Python engine's)."""

    def __init__(self, lib: ctypes.CDLL, n: int, structure=None, step_limit: float = 1e300,
                 cholesky_min: int = 64):
        self.lib, self.n = lib, n
        self.w, self.nw = _newton_space(n)
        _set_profiles(self.w, self.nw, structure, n)
        self.nw["ss"][:] = 1.0
        self.nw["ss_l2"][:] = 1.0
        self.w.ss_l2 = self.nw["ss_l2"].ctypes.data
        self.w.step_limit, self.w.chol_min = float(step_limit), int(cholesky_min)

    @property
    def profile_used(self) -> int:
        """The envelope profile of the last factorisation (-1: dense)."""
        return int(self.w.prof_used)

    def positive_definite(self, Hs: np.ndarray, pd_tol: float) -> bool:
        self.nw["H"][:] = Hs
        self.w.pd_tol = float(pd_tol)
        return bool(self.lib.modarm_positive_definite(ctypes.addressof(self.w), self.n))

    def direction(self, Hs: np.ndarray, gs: np.ndarray) -> np.ndarray | None:
        """−Hs⁻¹ gs within the step limit, or None where the kernel hands it to Python."""
        self.nw["H"][:] = Hs
        self.nw["gs"][:] = gs
        ok = self.lib.modarm_direction(ctypes.addressof(self.w), self.n)
        return self.nw["dz"].copy() if ok else None


class FirstAttempt:
    """A simulator tick's first attempt in one call of ``native.c``
    (``modarm_follow_first``): the secant guess
    (:func:`~modarm.physics.engine.python.secant_guess`) from the last states, Newton's
    iteration from it with the stability test, and at a converged answer the
    continuation's jump and the admissibility test (every ``x[positive]`` > 0).  For a
    problem without gauge and retract; its own Newton settings (fixed) and work space,
    beside the kernel's.

    Parameters
    ----------
    kernel : NativeAssembly
    n_params : int
    settings : StepSettings
        With ``newton.ss_l2`` and ``positive`` set.
    """

    def __init__(self, kernel: "NativeAssembly", n_params: int, settings: StepSettings) -> None:
        self.kernel, self.lib, self.settings = kernel, kernel.lib, settings
        ns = settings.newton
        n = kernel.asm.n
        w, nw = self.w, self._nw = _newton_space(n)
        nw["s"][:] = ns.s
        nw["ss"][:] = np.ravel(ns.ss)
        nw["ss_l2"][:] = np.ravel(ns.ss_l2)
        w.ss_l2, w.pd_tol = nw["ss_l2"].ctypes.data, float(ns.pd_tol)
        w.stop, w.max_iter = float(ns.stop), int(ns.max_iter)
        w.step_limit, w.chol_min = float(ns.step_limit), int(ns.cholesky_min)
        w.n_dirs = 0
        _set_profiles(w, nw, ns.structure, n)
        f = self.f = _Follow()
        self._pos = _i64(settings.positive)
        self._lin, self._xg, self._Hs = np.zeros(n), np.zeros(n), np.zeros((n, n))
        f.np, f.agreement, f.jump_tol = int(n_params), float(settings.agreement), float(settings.jump_tol)
        f.n_pos, f.pos = len(self._pos), self._pos.ctypes.data if len(self._pos) else None
        f.lin, f.xg, f.Hs = self._lin.ctypes.data, self._xg.ctypes.data, self._Hs.ctypes.data
        # the states are copied in (a few hundred numbers): cheaper than reading each
        # array's address, and any memory layout will do
        self._X, self._Pm, self._target = np.zeros((3, n)), np.zeros((3, n_params)), np.zeros(n_params)
        f.x0, f.x1, f.x2 = (self._X[i].ctypes.data for i in range(3))
        f.p0, f.p1, f.p2 = (self._Pm[i].ctypes.data for i in range(3))
        f.target = self._target.ctypes.data
        self._args = (kernel._ps, ctypes.addressof(w), ctypes.addressof(f))

    def __call__(self, xs, ps, target, p1) -> StepAttempt:
        """From the states' coordinates ``xs`` and parameters ``ps`` (the start first, then
        up to two before it), for the loads ``target``, solved at ``p1``."""
        f = self.f
        f.hist = len(xs) - 1
        X, P = self._X, self._Pm
        for i, (x, p) in enumerate(zip(xs, ps)):
            X[i] = x
            P[i] = p
        self._target[:] = target
        kernel = self.kernel
        kernel._set_params(p1)
        before = kernel.s.evaluations
        self.lib.modarm_follow_first(*self._args)
        kernel.asm.calls += kernel.s.evaluations - before
        if kernel._pairs is not None:
            kernel._pairs_done()
        w, nw = self.w, self._nw
        code = NewtonCode(w.code)
        pd = w.pd
        run = NewtonRun(code, int(w.iterations), float(w.gmax), nw["xs"].copy(), float(nw["U"][0]),
                        nw["g"].copy(), nw["H"].copy(), None if pd < 0 else pd == 1)
        return StepAttempt(run, self._xg.copy() if f.guess else None,
                           self._Hs.copy() if code == NewtonCode.CONVERGED else None,
                           float(f.jump), bool(f.admissible))


class NativeDynamics:
    """:meth:`~modarm.physics.dynamics.VariationalIntegrator.step` in C (``native.c``:
    ``modarm_dyn_step``), for an arm with a native kernel, a compiled geometry and a
    vertex mass matrix M_s ⊗ I₃."""

    def __init__(self, kernel: NativeAssembly, geometry_fn, n: int, nv: int, ne: int,
                 Ms: np.ndarray, s: np.ndarray, c: np.ndarray, L: float, damped: bool, tol: float):
        self.kernel, self.n, self.nv, self.ne = kernel, n, nv, ne
        lib = kernel.lib
        lib.modarm_dyn_step.argtypes = [_P, _P]
        self.buf = {}

        def z(name, *shape, dtype=float):
            a = self.buf[name] = np.zeros(shape if shape else 1, dtype)
            return a.ctypes.data
        d = self.d = _Dyn()
        d.n, d.nv, d.ne, d.L, d.damped, d.tol = n, nv, ne, float(L), int(damped), float(tol)
        self.buf["s"], self.buf["c"] = _f64(s).copy(), _f64(c).copy()
        d.s, d.c = self.buf["s"].ctypes.data, self.buf["c"].ctypes.data
        rows, cols = np.nonzero(Ms)
        self.buf["ms_row"], self.buf["ms_col"] = _i64(rows), _i64(cols)
        self.buf["ms_val"] = _f64(Ms[rows, cols])
        d.ms_nnz = len(rows)
        d.ms_row, d.ms_col = self.buf["ms_row"].ctypes.data, self.buf["ms_col"].ctypes.data
        d.ms_val = self.buf["ms_val"].ctypes.data
        gx, gV, gJ, gl, gJl = (np.zeros(k) for k in (n, nv, nv * n, ne, ne * n))
        self.geo = _Call(geometry_fn, [gx], [gV, gJ, gl, gJl])
        self.buf["geo_table"] = np.array(self.geo.pointers, np.uint64)
        d.geo_call = self.buf["geo_table"].ctypes.data
        d.geo_x, d.geo_V, d.geo_J, d.geo_l, d.geo_Jl = (a.ctypes.data for a in (gx, gV, gJ, gl, gJl))
        gemm, gesv = lapack("dgemm", 13), lapack("dgesv", 8)
        if gemm is None or gesv is None or gemm[1] is not gesv[1]:
            raise _Unavailable("no BLAS dgemm / LAPACK dgesv")
        d.gemm = ctypes.cast(gemm[0], ctypes.c_void_p).value
        d.gesv = ctypes.cast(gesv[0], ctypes.c_void_p).value
        d.lapack64 = 1 if gesv[1] is ctypes.c_int64 else 0
        for k, size in (("x0", n), ("mu0", n), ("V0", nv), ("J0T", nv * n), ("l0", ne),
                        ("Jl0T", ne * n), ("x1", n), ("mu1", n), ("A0", n * nv), ("xm", n),
                        ("R", n), ("Rt", n), ("dx", n), ("xt", max(n, nv)), ("K0", n * n),
                        ("K", n * n), ("S", ne * n), ("W", ne * n), ("dV", nv), ("cl", max(1, ne))):
            setattr(d, k, z(k, size))
        d.ipiv = z("ipiv", n, dtype=np.int64)
        for part in ("out", "pa", "pb"):
            pp = getattr(d, part)
            for k, size in (("V", nv), ("JT", nv * n), ("l", max(1, ne)), ("JlT", max(1, ne * n)),
                            ("g", n), ("H", n * n), ("imp", n)):
                setattr(pp, k, z(f"{part}.{k}", size))
        self._pd = ctypes.addressof(d)

    def step(self, x0, mu0, geo0, x1, p_mid, h: float, max_iter: int) -> DynamicStep:
        """One step from (x0, μ0) with the geometry ``geo0`` at x0 (V, J, l, J_l as the
        integrator's ``geometry`` returns them) from the predictor ``x1``."""
        b, d, n, nv, ne = self.buf, self.d, self.n, self.nv, self.ne
        self.kernel.asm.set_params(p_mid)
        V0, J0, l0, Jl0 = geo0
        b["x0"][:] = x0
        b["mu0"][:] = mu0
        b["V0"][:] = V0
        b["J0T"].reshape(n, nv)[:] = J0.T
        if ne:
            b["l0"][:] = l0
            b["Jl0T"].reshape(n, ne)[:] = Jl0.T
        b["x1"][:] = x1
        d.h, d.max_iter = float(h), int(max_iter)
        before = self.kernel.s.evaluations
        self.kernel.lib.modarm_dyn_step(self.kernel._ps, self._pd)
        self.kernel.asm.calls += self.kernel.s.evaluations - before
        geo = (b["out.V"].copy(), b["out.JT"].reshape(n, nv).T.copy(), b["out.l"][:ne].copy(),
               b["out.JlT"][:ne * n].reshape(n, ne).T.copy())
        return DynamicStep(DynamicCode(d.code), int(d.iterations), float(d.err), b["x1"].copy(),
                           b["mu1"].copy(), geo, b["out.g"].copy())


def native_dynamics(kernel: "NativeAssembly", integrator) -> NativeDynamics | None:
    """The C step for a :class:`~modarm.physics.dynamics.VariationalIntegrator` on the
    kernel ``kernel``, or None (the geometry interpreted, a mass matrix not M_s ⊗ I₃)."""
    if integrator._Ms is None:
        return None
    integrator.geometry(integrator.model.x_rest)       # makes the geometry's Function
    fn, n, nv, ne = integrator._geometry
    try:
        return NativeDynamics(kernel, fn.fn, n, nv, ne, integrator._Ms, integrator.s,
                              integrator.el.c, integrator.L, integrator.damped, integrator.TOL)
    except _Unavailable:
        return None


def native_assembly(asm) -> NativeAssembly | None:
    """The kernel for ``asm``, or None where it does not apply (more than one strut-pair
    set, a piece not compiled, no compiler, the options' kernel ``python``)."""
    if not enabled(asm.options) or len(asm.pair_sets) > 1:
        return None
    lib = kernel(asm.options)
    if lib is None:
        return None
    try:
        return NativeAssembly(asm, lib)
    except _Unavailable:
        return None


class NativeEngine:
    """:class:`~modarm.physics.engine.protocol.Engine` in C (``native.c``), on an
    assembly whose pieces are all compiled.  Where Newton's direction needs the
    Hessian's eigenvalues (H singular or indefinite), or a retract the kernel does not
    know, it continues in Python (:func:`~modarm.physics.engine.python.iterate`) with
    the kernel's own evaluation."""

    name = "native"

    def __init__(self, kernel: NativeAssembly):
        self.kernel = kernel
        self.evaluate = kernel
        self._first: dict[int, tuple] = {}
        self._dynamics: dict[int, tuple] = {}

    @property
    def structure(self):
        """The assembly's Hessian envelope (:attr:`~modarm.physics.assembly.Assembly.structure`)."""
        return self.kernel.asm.structure

    def newton(self, x0, p, settings: NewtonSettings) -> NewtonRun:
        if settings.retract is not None and settings.directions is None:
            U, g, H = self.evaluate(x0, p)
            return iterate(self.evaluate, x0, U, g, H, p, 0, settings)
        run = self.kernel.newton(x0, p, settings)
        if run.code != NewtonCode.DIRECTION_IN_PYTHON:
            return run
        return iterate(self.evaluate, run.x, run.U, run.g, run.H, p, run.iterations, settings)

    def newton_many(self, X0, P, settings: NewtonSettings) -> list[NewtonRun]:
        return [self.newton(X0[i], P[i], settings) for i in range(len(X0))]

    def quasi_static_step(self, xs, ps, target, p1, settings: StepSettings) -> StepAttempt:
        ns = settings.newton
        if ns.ss_l2 is None or ns.retract is not None or settings.positive is None:
            # a gauge, a retract or an admissibility test of its own: the guess and the
            # tests in Python around the kernel's Newton
            guess = secant_guess(xs, ps, target, ns.s, settings.agreement)
            x0 = xs[0] if guess is None else guess
            x = np.array(x0, float) if ns.retract is None else ns.retract(np.array(x0, float))
            run = self.newton(x, p1, ns)
            jump = float(np.max(np.abs(run.x - xs[0]) / ns.s))
            return StepAttempt(run, guess, None, jump, bool(settings.admissible(run.x)))
        entry = self._first.get(id(settings))
        if entry is None or entry[0] is not settings:
            entry = self._first[id(settings)] = (settings, FirstAttempt(self.kernel, len(p1), settings))
        attempt = entry[1](xs, ps, target, p1)
        if attempt.run.code != NewtonCode.DIRECTION_IN_PYTHON:
            return attempt
        r = attempt.run
        run = iterate(self.evaluate, r.x, r.U, r.g, r.H, p1, r.iterations, ns)
        return StepAttempt(run, attempt.guess, None, float(np.max(np.abs(run.x - xs[0]) / ns.s)),
                           bool(settings.admissible(run.x)))

    def dynamic_stepper(self, integrator):
        entry = self._dynamics.get(id(integrator))
        if entry is None or entry[0] is not integrator:
            stepper = native_dynamics(self.kernel, integrator)
            if stepper is None:
                stepper = PythonDynamics(integrator, self.evaluate)
            entry = self._dynamics[id(integrator)] = (integrator, stepper)
        return entry[1]


def engine_for(asm) -> "NativeEngine | PythonEngine":
    """The engine of an :class:`~modarm.physics.assembly.Assembly`: native where its
    options allow it and every piece is compiled, else Python."""
    kernel_ = native_assembly(asm)
    if kernel_ is not None:
        return NativeEngine(kernel_)
    return PythonEngine(asm.evaluate_python, structure=lambda: asm.structure)


__all__ = ["NativeAssembly", "NativeEngine", "NativeFactor", "FirstAttempt", "NativeDynamics", "native_assembly",
           "native_dynamics", "engine_for", "kernel", "enabled", "kernel_source", "struct_lists",
           "check_layout"]
