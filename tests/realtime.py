"""A real-time test's processes at the priority an operator gives a real-time run on a
shared machine (``chrt -f 10``, docs/hardware.md): the scheduler's delays under load (tens
of ms with a few busy processes per core) are not what these tests measure."""
from __future__ import annotations

import os


def priority() -> None:
    """This process at SCHED_FIFO 10 (a ``preexec_fn`` for a child).  Needs root or
    CAP_SYS_NICE; without it, ``nice``, and without that the normal priority."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except (OSError, AttributeError):
        try:
            os.nice(-10)
        except OSError:
            pass


class realtime:
    """This process at :func:`priority`'s SCHED_FIFO 10 for a ``with`` block, then back."""

    def __enter__(self):
        self.before = None
        try:
            self.before = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        except (OSError, AttributeError):
            self.before = None
        return self

    def __exit__(self, *exc):
        if self.before is not None:
            os.sched_setscheduler(0, self.before[0], self.before[1])
