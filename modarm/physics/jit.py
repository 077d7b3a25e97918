"""Compile CasADi Functions to C once per machine and reuse them.

CasADi's virtual machine costs ~3 ns per instruction; a module's energy with its
Hessian is ~20 000 instructions (~60–80 µs a call).  The same Function compiled by gcc
runs in ~5 µs.  Compiling takes ~2 s, so the shared object is cached on disk, keyed by
the SHA-256 of the generated C source: a later process (or test) loads it in
milliseconds.  Without a C compiler, or with ``MODARM_JIT=0``, the interpreted
Function is used unchanged (same results, slower).

Cache folder: ``$MODARM_CACHE`` or ``~/.cache/modarm``.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

CFLAGS = ("-O1", "-shared", "-fPIC")


def cache_dir() -> Path:
    return Path(os.environ.get("MODARM_CACHE") or Path.home() / ".cache" / "modarm") / "jit"


def compile_function(fn: ca.Function) -> ca.Function:
    """``fn`` compiled to a shared object (cached), or ``fn`` itself when that is not
    possible.  Inputs, outputs and numbers are identical either way."""
    if os.environ.get("MODARM_JIT", "1") == "0":
        return fn
    cc = shutil.which(os.environ.get("CC", "gcc"))
    if cc is None:
        return fn
    gen = ca.CodeGenerator(fn.name(), {"with_header": False})
    gen.add(fn)
    source = gen.dump()
    key = hashlib.sha256((source + " ".join(CFLAGS)).encode()).hexdigest()[:24]
    folder = cache_dir()
    lib = folder / f"{fn.name()}_{key}.so"
    if not lib.exists():
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder) as tmp:
                c_file = Path(tmp) / f"{fn.name()}.c"
                c_file.write_text(source)
                out = Path(tmp) / lib.name
                subprocess.run([cc, *CFLAGS, str(c_file), "-o", str(out), "-lm"], check=True,
                               capture_output=True, timeout=300)
                os.replace(out, lib)  # atomic: concurrent processes never see half a file
        except (OSError, subprocess.SubprocessError):
            return fn
    try:
        return ca.external(fn.name(), str(lib))
    except RuntimeError:
        return fn
