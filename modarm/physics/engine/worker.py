"""The background compiler: what a first run queued, compiled in parallel for the next.

A process that meets a Function not yet compiled on this machine queues it
(:mod:`modarm.physics.engine.queue`) and starts this worker as a detached process
(``python -m modarm.physics.engine.worker JIT_DIR JOBS CC``, in its own session, at low
priority, with no terminal).  The worker compiles the queue ``JOBS`` at a time (gcc
processes in parallel, as many as the expected compiler memory of the running ones fits
half the memory the system has available: a 3D module's Function takes gcc most of a
gigabyte), each under the same per-Function lock as any other compilation,
records each result's size and hash, and exits when the queue stays empty.  One worker
runs per cache folder at a time (an OS lock); a process that queues while one runs
leaves the work to it.

The worker outlives the command that started it on purpose (a compile of a few tens of
seconds is what the next run saves); it never runs longer than its queue, and a
failed compilation only leaves the Function interpreted.
"""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from .build import (KERNEL_CFLAGS, MemoryBudget, available_memory, compile_function, compile_lock, gcc,
                    install, sweep_stale_builds, verified)
from .queue import IDLE_S, pending, queue_dir, worker_lock


#: the share of the available memory the worker's compilations may take together
MEMORY_SHARE = 0.5
#: the budget where the system does not say what it has, bytes
MEMORY_UNKNOWN = 2 << 30


def memory_budget() -> MemoryBudget:
    avail = available_memory()
    return MemoryBudget(int(MEMORY_SHARE * avail) if avail is not None else MEMORY_UNKNOWN)


def _compile_entry(entry: Path, jit: Path, cc: str, budget: MemoryBudget | None = None) -> None:
    """Compile one queue entry into its shared object (skipped where another process
    compiles or has compiled it); the entry is removed in every case."""
    lib = jit / entry.name[: -len(entry.suffix)]
    try:
        with compile_lock(jit, lib.name, wait=False) as waited:
            if waited is None or verified(lib):
                return
            if entry.suffix == ".c":
                with tempfile.TemporaryDirectory(dir=jit, prefix=".build-") as tmp:
                    src = Path(tmp) / "kernel.c"
                    src.write_text(entry.read_text())
                    out = Path(tmp) / lib.name
                    gcc(cc, src, out, timeout=600, budget=budget, flags=KERNEL_CFLAGS)
                    install(out, lib)
            else:
                import casadi as ca
                compile_function(ca.Function.deserialize(entry.read_text()), lib, cc, budget)
    except (OSError, RuntimeError):
        pass                     # left interpreted; a later run queues it again
    finally:
        with contextlib.suppress(OSError):
            entry.unlink()


def run(jit: Path, jobs: int, cc: str, budget: MemoryBudget | None = None) -> int:
    """The worker's loop (see the module docstring); returns how many entries it took.
    ``budget``: the compilations' memory (None: :func:`memory_budget`)."""
    budget = memory_budget() if budget is None else budget
    done = 0
    while True:
        with worker_lock(jit) as held:
            if not held:
                return done              # another worker has the folder
            sweep_stale_builds(jit)      # what killed compilations left behind
            idle_since = time.monotonic()
            with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
                while time.monotonic() - idle_since < IDLE_S:
                    entries = pending(queue_dir(jit))
                    if not entries:
                        time.sleep(0.1)
                        continue
                    list(pool.map(lambda e: _compile_entry(e, jit, cc, budget), entries))
                    done += len(entries)
                    idle_since = time.monotonic()
        # released: an entry queued just now, by a process that saw the lock held, is
        # taken by a second round rather than left behind
        if not pending(queue_dir(jit)):
            return done


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 3:
        print("usage: python -m modarm.physics.engine.worker JIT_DIR JOBS CC", file=sys.stderr)
        return 2
    with contextlib.suppress(OSError, AttributeError):
        os.nice(10)                      # the commands come first where both want the CPU
    run(Path(args[0]), int(args[1]), args[2])
    return 0


if __name__ == "__main__":
    sys.exit(main())
