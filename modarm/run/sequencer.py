"""Drive any :class:`~modarm.run.backend.Backend` through a flattened plan.

Timing without drift: step n is issued at ``t0 + planned_n`` on a monotonic clock
(never at the sum of the previous steps' actual durations), and between steps
``backend.advance`` is called on the fixed tick grid ``k / tick_hz``.  In real time
the sequencer sleeps until ~2 ms before a deadline and busy-waits the rest; in fast
mode run time is simulated and the ticks run as fast as the backend allows.  A
real-time run keeps to its plan or stops: a step whose valve commands are applied
(acknowledged, on a link that acknowledges) more than ``max_lateness_s`` after its
planned time aborts the run (:class:`LateStepError`); more than half of it is warned
about once (a ``warning: `` message to every sink).

Safety: the plan is checked against the valve map and limits before the backend is
opened (no byte sent for a bad plan).  On Ctrl-C, SIGTERM, any exception or a
backend fault every valve is vented, the backend closed, the sinks told and closed
(files complete up to the abort), then :class:`~modarm.errors.AbortedRun` is raised.
"""
from __future__ import annotations

import gc
import math
import signal
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

from modarm.checks import OutputError
from modarm.errors import AbortedRun, ConfigError, ModarmError
from modarm.plan import VENT, PlanStep, ValveSpec, check_plan
from modarm.run.backend import Backend, NullSink, RunSink

_SPIN_S = 0.002   # busy-wait the last ~2 ms before a deadline (sleep overshoots ~0.1-1 ms)
_EPS_S = 1e-9
#: the default bound on a real-time step's lateness, s (a sequence's realtime.max_lateness_ms)
MAX_LATENESS_S = 0.050


class LateStepError(ModarmError):
    """A real-time step started later than the sequence allows (the run aborts)."""


@dataclass
class StepRecord:
    name: str
    cycle: int
    planned_s: float
    start_s: float
    end_s: float | None = None
    #: real time: when its valve commands were applied (acknowledged where the link
    #: acknowledges), s; the step's lateness is ``confirmed_s - planned_s``
    confirmed_s: float | None = None


@dataclass
class RunResult:
    steps: list[StepRecord]
    wall_s: float
    run_s: float


class _Terminated(Exception):
    """Raised by the SIGTERM handler inside the run."""


class Sequencer:
    """Run a plan on a backend, feeding sinks.

    Parameters
    ----------
    plan : list of PlanStep
        From :func:`modarm.config.sequence.load_sequence` (``.plan``).
    backend : Backend
    sinks : sequence of RunSink
        Observers (RunLog, RerunSink, ...); they are closed at the end of the run.
    valves : tuple of ValveSpec
        The arm's valve map (checked against the plan before anything is opened).
    supply_mpa : float, MPa
    mode : {"fast", "realtime"}
    tick_hz : float, Hz
        Rate of ``backend.advance`` calls between step boundaries.
    clock : callable, optional
        Monotonic clock in s (tests).
    max_lateness_s : float, s
        Real time: a step whose valve commands are applied (acknowledged, on a link that
        acknowledges) later than this after its planned time aborts the run
        (:class:`LateStepError`, vented, exit 1); later than half of it is warned about
        once, to every sink (a message starting ``warning: ``).
    """

    def __init__(self, plan: Sequence[PlanStep], backend: Backend, sinks: Iterable[RunSink],
                 mode: str = "fast", *, valves: tuple[ValveSpec, ...], supply_mpa: float,
                 tick_hz: float = 100.0, clock: Callable[[], float] = time.perf_counter,
                 max_lateness_s: float = MAX_LATENESS_S, control=None) -> None:
        if mode not in ("fast", "realtime"):
            raise ConfigError(f"mode must be 'fast' or 'realtime', got {mode!r}")
        if not tick_hz > 0:
            raise ConfigError(f"tick_hz must be > 0, got {tick_hz!r}")
        if not plan:
            raise ConfigError("empty plan: a sequence needs at least one step")
        self.plan, self.backend, self.sinks = list(plan), backend, list(sinks)
        self.valves, self.supply_mpa = tuple(valves), float(supply_mpa)
        self.mode, self.tick_hz, self.clock = mode, float(tick_hz), clock
        if not max_lateness_s > 0:
            raise ConfigError(f"max_lateness_s must be > 0, got {max_lateness_s!r}")
        self.max_lateness_s = float(max_lateness_s)
        self._warned_late = False
        #: a closed loop (modarm.control.loop.ControlLoop): told of every step, asked
        #: after every tick for the valve commands of its control steps
        self.control = control
        self.records: list[StepRecord] = []
        self._energised: dict[str, bool] = {}
        self._t = 0.0
        self._t0 = 0.0
        self._shutting_down = False
        self._ever_energised = False
        self._vent_doubt: str | None = None
        #: outputs that failed when their sinks were closed (raised after the vent)
        self.output_errors: list[ModarmError] = []

    # ------------------------------------------------------------------ public
    def run(self) -> RunResult:
        """Run the whole plan; vent and close at the end whatever happens."""
        check_plan(self.plan, self.valves)       # before the first byte
        wall0 = time.perf_counter()
        previous = self._install_sigterm()
        failure: BaseException | None = None
        opened = False
        frozen = False
        try:
            self.backend.open(self.valves, self.supply_mpa, _Fanout(self.sinks, self))
            opened = True
            if self.mode == "realtime":
                # what exists now (the arm, its compiled functions, the modules) is never
                # garbage: a full collection over it stalls a tick by tens of ms
                gc.freeze()
                frozen = True
            self._run_plan()
        except BaseException as exc:  # noqa: BLE001 - every way out vents the valves
            failure = exc
        finally:
            if frozen:
                gc.unfreeze()
            # no signal may cut the vent short: Ctrl-C and SIGTERM wait until it is done
            self._shutting_down = True
            previous_int = self._hold_sigint()
            try:
                vented = self._shut_down(failure, opened)
            finally:
                self._restore_sigterm(previous)
                self._restore_sigint(previous_int)
        lost = "".join(f"; {exc}" for exc in self.output_errors)
        said = _vent_text(vented, self._ever_energised, self._vent_doubt)
        if failure is not None:
            reason = _reason(failure)
            if not self.records and isinstance(failure, ConfigError):
                # refused by the device before the first step (e.g. fewer channels than
                # the valve map): bad input, and nothing was ever energised
                raise ConfigError(f"{failure}; the run did not start, {said}{lost}") from None
            verb = "aborted" if self.records else "did not start"
            raise AbortedRun(f"run {verb} at t = {self._t:.3f} s{self._where()}: {reason}; "
                             f"{said}{lost}") from failure
        if not vented:
            raise AbortedRun(f"run ended at t = {self._t:.3f} s but {_vent_text(vented)}{lost}")
        if self.output_errors:
            raise OutputError(f"the run completed ({said}), but {lost[2:]}")
        return RunResult(self.records, time.perf_counter() - wall0, self._t)

    # ---------------------------------------------------------------- the loop
    def _run_plan(self) -> None:
        end_s = self.plan[-1].planned_start_s + self.plan[-1].duration_s
        n_ticks = int(math.floor(end_s * self.tick_hz + 1e-6))
        self._t0 = self.clock()
        if (self.control is not None and self.mode == "realtime"
                and hasattr(self.backend, "take_readings")):
            # readings from a device: the loop's safety checks (a silent sensor) on the
            # real run time, not on the tick's planned time (a stalled link stretches the
            # ticks); a simulated arm's readings keep the ticks' time
            self.control.clock = lambda: self.clock() - self._t0
        i = 0
        for k in range(n_ticks + 1):
            tick = k / self.tick_hz
            while i < len(self.plan) and self.plan[i].planned_start_s <= tick + _EPS_S:
                self._issue(self.plan[i], i)
                i += 1
            self._advance(tick)
        while i < len(self.plan):  # steps shorter than one tick at the very end
            self._issue(self.plan[i], i)
            i += 1
        if end_s > n_ticks / self.tick_hz + _EPS_S:
            self._advance(end_s)
        if self.records:
            self.records[-1].end_s = self._t

    def _issue(self, step: PlanStep, index: int = 0) -> None:
        planned = step.planned_start_s
        start = self._wait_until(planned)
        if self.records:
            self.records[-1].end_s = start
        self.records.append(StepRecord(step.name, step.cycle, planned, start))
        self._t = start
        for sink in self.sinks:
            sink.step(start, step.name, step.cycle, planned)
        if step.commands:
            self._command(start, step.commands)
        if self.mode == "realtime":
            self._keep_to_plan(step, start)
        if self.control is not None:
            self.control.begin(start, index, step.commands, step.cycle)

    def _keep_to_plan(self, step: PlanStep, start: float) -> None:
        """A real-time step is on time when its commands are applied (on a link that
        acknowledges: acknowledged) within the bound of its planned time; later aborts,
        later than half the bound is warned about once."""
        done = self.clock() - self._t0
        self.records[-1].confirmed_s = done
        for sink in self.sinks:
            confirmed = getattr(sink, "confirmed", None)   # an optional sink method
            if confirmed is not None:
                confirmed(done)
        late, applying = done - step.planned_start_s, done - start
        bound_ms = 1e3 * self.max_lateness_s
        what = (f"step '{step.name}' started {1e3 * late:.1f} ms late "
                f"({1e3 * applying:.1f} ms of it applying its valve commands)")
        if late > self.max_lateness_s:
            raise LateStepError(f"{what}; the sequence allows {bound_ms:g} ms "
                                f"(realtime: max_lateness_ms): the run cannot keep to its plan")
        if late > self.max_lateness_s / 2 and not self._warned_late:
            self._warned_late = True
            for sink in self.sinks:
                sink.message(done, f"warning: {what}: more than half the {bound_ms:g} ms the "
                                   f"sequence allows (realtime: max_lateness_ms); a slower link "
                                   f"aborts the run")

    def _command(self, t_s: float, commands) -> None:
        self._ever_energised |= any(c.energised for c in commands.values())
        # pessimistic before the call: a command that fails halfway may still have
        # energised some valves, and those must get their vent entry on abort
        for vid, cmd in commands.items():
            self._energised[vid] = self._energised.get(vid, False) or cmd.energised
        self.backend.apply(t_s, commands)
        for vid, cmd in commands.items():
            self._energised[vid] = cmd.energised
        for sink in self.sinks:
            sink.valves(t_s, commands)

    def _advance(self, tick: float) -> None:
        started = self._wait_until(tick)
        if self.control is not None and self.mode == "realtime" and self.control.step is not None:
            late = started - tick
            if late > self.max_lateness_s:
                raise LateStepError(f"control tick at t = {tick:.3f} s started {1e3 * late:.1f} "
                                    f"ms late; the sequence allows {1e3 * self.max_lateness_s:g} "
                                    "ms (realtime: max_lateness_ms): the closed loop cannot "
                                    "keep to its plan")
        self._t = tick
        state = self.backend.advance(tick)
        if self.control is not None:
            commands, state = self.control.tick(tick, state)
            if commands:
                self._command(tick, commands)
        if state:
            for sink in self.sinks:
                sink.state(tick, state)

    def _wait_until(self, t_s: float) -> float:
        """Return the run time at which the caller goes ahead (measured in real time)."""
        if self.mode == "fast":
            return t_s
        deadline = self._t0 + t_s
        while True:
            remaining = deadline - self.clock()
            if remaining <= 0:
                break
            if remaining > _SPIN_S:
                time.sleep(remaining - _SPIN_S)
        return self.clock() - self._t0

    # ----------------------------------------------------------------- shutdown
    def _shut_down(self, failure: BaseException | None, opened: bool) -> bool:
        """Vent, close, tell and close the sinks; True when the vent was delivered."""
        t = self._now()
        confirmed = False
        try:
            confirmed = self.backend.vent_all() is not False
        except BaseException:  # noqa: BLE001 - keep going: close vents too
            pass
        # delivered but not confirmable (Firmata with a board that stopped answering)
        self._vent_doubt = getattr(self.backend, "vent_doubt", None) if confirmed else None
        try:
            self.backend.close()
        except BaseException:  # noqa: BLE001
            pass
        if self.control is not None:
            try:   # its last step's entry, after the vent and before the sinks close
                self.control.close()
            except BaseException:  # noqa: BLE001 - one broken part must not stop the rest
                pass
        # the log says vented only when the vent was delivered; otherwise the state of
        # the valves is unknown and the log says that instead
        commands = {vid: VENT for vid, on in self._energised.items() if on}
        if confirmed:
            self._energised = {vid: False for vid in self._energised}
        for sink in self.sinks:
            try:
                if commands and confirmed:
                    sink.valves(t, commands)
                if failure is not None:
                    reason = _reason(failure)
                    sink.message(t, f"ABORTED{self._where()}: {reason}; "
                                    f"{_vent_text(confirmed, self._ever_energised, self._vent_doubt)}")
                    sink.abort(t, reason)
                else:
                    if self._vent_doubt:   # a run that ends well must not hide this
                        sink.message(t, f"warning: the vent was sent but {self._vent_doubt}: "
                                        f"check that every valve is vented")
                    sink.message(t, f"run complete; {_vent_text(confirmed, True, self._vent_doubt)}")
            except BaseException:  # noqa: BLE001 - one broken sink must not stop the others
                pass
        for sink in self.sinks:
            try:
                sink.close()
            except ModarmError as exc:   # an output that could not be written: said after
                self.output_errors.append(exc)
            except BaseException:  # noqa: BLE001 - one broken sink must not stop the others
                pass
        self._t = t
        return confirmed

    def _now(self) -> float:
        if self.mode == "realtime" and self._t0:
            return max(self._t, self.clock() - self._t0)
        return self._t

    def _where(self) -> str:
        if not self.records:
            return ""
        r = self.records[-1]
        return f" in step '{r.name}'" + (f" (cycle {r.cycle})" if r.cycle else "")

    # ------------------------------------------------------------------ signals
    def _install_sigterm(self):
        if threading.current_thread() is not threading.main_thread():
            return None

        def handler(signum, frame):
            if not self._shutting_down:   # during the vent a signal only waits
                raise _Terminated("SIGTERM")
        try:
            return signal.signal(signal.SIGTERM, handler)
        except ValueError:
            return None

    @staticmethod
    def _restore_sigterm(previous) -> None:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)

    @staticmethod
    def _hold_sigint():
        """Ignore Ctrl-C while venting (a second Ctrl-C must not skip the vent)."""
        if threading.current_thread() is not threading.main_thread():
            return None
        try:
            return signal.signal(signal.SIGINT, signal.SIG_IGN)
        except ValueError:
            return None

    @staticmethod
    def _restore_sigint(previous) -> None:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


class _Fanout(NullSink):
    """What the backend logs to: every sink's io and messages (nothing else)."""

    def __init__(self, sinks: list[RunSink], seq: Sequencer):
        self._sinks, self._seq = sinks, seq

    def io(self, t_s: float, direction: str, data: bytes, note: str = "") -> None:
        for s in self._sinks:
            s.io(t_s, direction, data, note)

    def message(self, t_s: float, text: str) -> None:
        for s in self._sinks:
            s.message(t_s, text)


def _vent_text(confirmed: bool, ever_energised: bool = True, doubt: str | None = None) -> str:
    if not ever_energised:   # a run that failed to start claims no vent it never needed
        return "no valve was energised"
    if confirmed and doubt:
        return f"vent sent ({doubt})"
    if confirmed:
        return "all valves vented"
    return "the vent could NOT be delivered: valves may still be energised, shut off the air supply"


def _reason(exc: BaseException) -> str:
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (Ctrl-C)"
    if isinstance(exc, _Terminated):
        return "terminated (SIGTERM)"
    text = str(exc) or type(exc).__name__
    return f"{type(exc).__name__}: {text}"


__all__ = ["Sequencer", "StepRecord", "RunResult", "LateStepError", "MAX_LATENESS_S"]
