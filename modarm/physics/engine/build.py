"""Building compiled code: the compiler, its flags, the locks, verified artefacts.

Every shared object is recorded with its size and SHA-256 when it is built (a ``.sum``
file beside it) and :func:`verified` before it is loaded; builds go to a temporary name
in the cache folder and are :func:`install` ed by atomic renames, so a killed
compilation never leaves half a file; a compilation holds an OS lock of its own
(:func:`compile_lock`), released when its holder exits, whatever the reason.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
import time
from pathlib import Path

import casadi as ca

from .options import EngineOptions

#: -O2, not -O1: the generated code is long straight-line arithmetic, and at -O2 gcc
#: schedules it better (measured: the 3D cap opening 1.13x faster, a 3D module's energy
#: and derivatives a third less time a call, the same numbers bit for bit; without
#: -march/-ffast-math gcc neither fuses nor reorders floating-point operations).  A
#: 3D module takes about twice as long to compile (7 -> 14 s, once per machine).
CFLAGS = ("-O2", "-shared", "-fPIC")
#: the native kernel (``native.c``) at -O3: its loops (the small LU and Cholesky
#: factorisations, the scatter, the dynamic step's residual) are vectorised there
#: (measured: about a fifth fewer of the kernel's own instructions a simulator tick,
#: the same numbers bit for bit: without -march/-ffast-math, no fused or reordered
#: floating-point operations, and reductions stay scalar).
KERNEL_CFLAGS = ("-O3", "-shared", "-fPIC")


def compiler(options: EngineOptions) -> str | None:
    """The C compiler's path when ``options`` compile at all and one is found, else None."""
    if not options.compiles:
        return None
    return shutil.which(options.compiler)


# ------------------------------------------------------------------ verified artefacts
def record_of(lib: Path) -> Path:
    """Where ``lib``'s size and hash are recorded: ``<lib>.sum``."""
    return lib.with_name(lib.name + ".sum")


def file_digest(path: Path) -> tuple[int, str]:
    """(size in bytes, SHA-256 hex) of a file."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while True:
            block = fh.read(1 << 20)
            if not block:
                break
            size += len(block)
            h.update(block)
    return size, h.hexdigest()


def verified(lib: Path) -> bool | None:
    """True when ``lib`` is exactly what was built (size and SHA-256 as recorded), None
    when there is no ``lib``, False when it is there but damaged or unrecorded."""
    try:
        st = lib.stat()
    except OSError:
        return None
    try:
        digest, size = record_of(lib).read_text().split()
        if int(size) != st.st_size:
            return False
        return file_digest(lib) == (int(size), digest)
    except (OSError, ValueError):
        return False


def install(built: Path, lib: Path) -> None:
    """Move the freshly built ``built`` (in ``lib``'s folder) into place as ``lib`` with
    its record: the record first, then the file, each by an atomic rename, so that a
    reader sees the old file, the new file or none, never half of one, and never loads a
    file whose record does not match (it then rebuilds, under the compile lock)."""
    size, digest = file_digest(built)
    tmp = lib.with_name(f".{lib.name}.sum.{os.getpid()}.tmp")
    tmp.write_text(f"{digest} {size}\n")
    os.replace(tmp, record_of(lib))
    os.replace(built, lib)


#: the compiler's peak memory per byte of generated C (an estimate, measured with gcc 12
#: at -O2 on CasADi's generated code: a 3D module's 0.63 MB of C took 0.73 GB, the
#: gripper's 1.0 MB 1.2 GB), and what any compilation takes at least
COMPILER_BYTES_PER_SOURCE_BYTE = 1200
COMPILER_BASE_BYTES = 64 << 20


def compiler_memory(source: Path) -> int:
    """The memory a compilation of the C file ``source`` is expected to need, bytes."""
    try:
        size = source.stat().st_size
    except OSError:
        size = 0
    return COMPILER_BASE_BYTES + COMPILER_BYTES_PER_SOURCE_BYTE * size


def available_memory() -> int | None:
    """The memory the system can give without swapping (``MemAvailable``), bytes, or
    None where it does not say."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


class MemoryBudget:
    """Compilations running at once within a memory budget: :meth:`reserve` waits until
    the expected memory of the running ones and the new one fits ``total`` bytes (one
    compilation always runs, however large).  Threads of one process share it."""

    def __init__(self, total: int):
        import threading
        self.total, self.used, self.running = int(total), 0, 0
        self.peak_running = 0
        self._cond = threading.Condition()

    @contextlib.contextmanager
    def reserve(self, need: int):
        with self._cond:
            while self.running and self.used + need > self.total:
                self._cond.wait()
            self.used += need
            self.running += 1
            self.peak_running = max(self.peak_running, self.running)
        try:
            yield
        finally:
            with self._cond:
                self.used -= need
                self.running -= 1
                self._cond.notify_all()


#: a build folder (``.build-*``) untouched this long belongs to no running compilation:
#: a compilation ends within its timeout (600 s) after waiting for memory behind at most
#: one compilation per core, so a day is far beyond any of them (and litter stays small)
STALE_BUILD_S = 86400.0


def sweep_stale_builds(jit: Path, older_than_s: float = STALE_BUILD_S) -> int:
    """Remove the build folders a killed compilation left in the cache folder ``jit``
    (``.build-*`` whose newest entry is older than ``older_than_s``); returns how many.
    A compilation in a temporary folder is removed with it when its process ends, but
    not when the process is killed (Ctrl-C during a first run, an OOM kill): without
    this, each such kill leaves its C file and half-built object behind for good."""
    now = time.time()
    removed = 0
    try:
        folders = [d for d in jit.iterdir() if d.name.startswith(".build-") and d.is_dir()]
    except OSError:
        return 0
    for d in folders:
        try:
            newest = max([d.stat().st_mtime] + [f.stat().st_mtime for f in d.iterdir()])
        except OSError:
            continue                        # gone meanwhile, or not ours to read
        if now - newest > older_than_s:
            shutil.rmtree(d, ignore_errors=True)
            removed += not d.exists()
    return removed


def compile_function(fn: ca.Function, lib: Path, cc: str, budget: MemoryBudget | None = None) -> None:
    """Generate ``fn``'s C and compile it into ``lib`` (verified and recorded), through a
    temporary file in ``lib``'s folder.  The caller holds ``lib``'s compile lock.

    Raises
    ------
    OSError
        The folder cannot be written, or the compiler failed or timed out.
    """
    gen = ca.CodeGenerator(fn.name(), {"with_header": False})
    gen.add(fn)
    lib.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=lib.parent, prefix=".build-") as tmp:
        c_file = Path(tmp) / f"{fn.name()}.c"
        c_file.write_text(gen.dump())
        out = Path(tmp) / lib.name
        gcc(cc, c_file, out, timeout=600, budget=budget)
        install(out, lib)
    sweep_stale_builds(lib.parent)


#: the longest a process waits for another's compilation of the same Function, s
LOCK_WAIT_S = 900.0


@contextlib.contextmanager
def compile_lock(folder: Path, lib_name: str, wait: bool = True):
    """An exclusive OS lock (``flock``) on ``folder/locks/<lib_name>.lock`` for the
    duration of one compilation; yields whether another process held it first (then
    the shared object is probably there), or None when it is held and ``wait`` is False
    (the background worker moves on to the next Function).  Where locks are not
    available (no ``fcntl``, a file system without them) it only yields False."""
    try:
        import fcntl
        (folder / "locks").mkdir(parents=True, exist_ok=True)
        fd = os.open(folder / "locks" / f"{lib_name}.lock", os.O_RDWR | os.O_CREAT, 0o644)
    except (ImportError, OSError):
        yield False
        return
    try:
        waited = False
        deadline = time.monotonic() + LOCK_WAIT_S
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:             # released by its holder, or at its exit
                if not wait:
                    waited = None
                    break
                waited = True
                if time.monotonic() > deadline:
                    break                       # never a deadlock: compile it here too
                time.sleep(0.05)
            except OSError:
                break                           # no locks here: compile without
        yield waited
    finally:
        os.close(fd)                            # releases the lock


def gcc(cc: str, source: Path, out: Path, timeout: float, budget: MemoryBudget | None = None,
        flags: tuple[str, ...] = CFLAGS) -> None:
    """Compile the C file ``source`` to the shared object ``out`` with ``flags``
    (:data:`CFLAGS`; the kernel's: :data:`KERNEL_CFLAGS`), within ``budget`` where one
    is given (:func:`compiler_memory` of it reserved).

    Raises
    ------
    OSError
        The compiler could not run, failed or timed out.
    """
    import subprocess   # here: ~4 ms of every start-up, and a start-up seldom compiles
    held = budget.reserve(compiler_memory(source)) if budget is not None else contextlib.nullcontext()
    with held:
        try:
            subprocess.run([cc, *flags, str(source), "-o", str(out), "-lm"], check=True,
                           capture_output=True, timeout=timeout)
        except subprocess.SubprocessError as exc:
            raise OSError(f"{cc} failed on {source.name}: {exc}") from None


__all__ = ["CFLAGS", "KERNEL_CFLAGS", "STALE_BUILD_S", "sweep_stale_builds", "compiler", "record_of",
           "file_digest", "verified", "install", "compile_function", "compile_lock", "gcc", "LOCK_WAIT_S",
           "MemoryBudget", "compiler_memory", "available_memory"]
