"""modarm as a library: what the command line does, as Python calls.

Everything here is re-exported by ``import modarm`` (see ``modarm.__all__`` and
docs/api.md).  The CLI (:mod:`modarm.cli`) is a thin layer over these functions.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from . import checks
from .errors import ConfigError
from .physics.engine.blas import single_threaded
from .plan import check_plan


def load_arm(path: str | Path, model: str | None = None, *, engine=None):
    """Read an arm YAML file and assemble it in ``model`` (``"c3"`` or ``"3d"``, or any
    registered model family; None: C3 unless a module type exists only in 3D or the
    mounting is not along the axis).

    Parameters
    ----------
    engine : EngineOptions, optional
        How its numbers are computed (:class:`modarm.physics.engine.EngineOptions`;
        None: the process's defaults, read from the environment once).

    Returns
    -------
    Arm
        ``modarm.solve(arm, {...}, modarm.Loads(torque_nmm=...))`` gives what it does.

    Raises
    ------
    ConfigError
        ``file:line: field: message`` for anything wrong in the file.
    """
    from .config.arm_file import load_arm as _load
    return build_arm_file(_load(str(path)), model, engine=engine)


def build_arm_file(loaded, model: str | None = None, *, mounting=None, engine=None):
    """The :class:`~modarm.arm.Arm` of a loaded arm file (``modarm.config.arm_file.LoadedArm``)
    in ``model`` (None: as :func:`load_arm` chooses), optionally with another
    ``mounting``, computed as ``engine`` says."""
    from .arm.build import build_arm
    s = loaded.spec
    return build_arm(loaded.modules, loaded.interfaces, mounting=mounting or s.mounting,
                     base=s.base, payload_kg=s.payload_g / 1000.0, contact_mm=loaded.contact_mm,
                     contact_stiffness=s.contact_stiffness_n_per_mm, limits_mpa=loaded.limits_mpa,
                     family=model, name=s.name, engine=engine)


def dynamics_config(loaded):
    """A loaded arm file's ``dynamics:`` (defaults where absent) as the
    :class:`~modarm.arm.dynamics.DynamicsConfig` of ``--dynamics`` and ``--modes``."""
    from .arm.dynamics import Damping, DynamicsConfig, ValveFlow
    from .config.arm_file import DynamicsSpec
    d = loaded.spec.dynamics or DynamicsSpec()
    return DynamicsConfig(
        end_mass_fraction=d.end_mass_fraction,
        damping=Damping(d.thread_damping_ns_per_mm, d.muscle_damping_ns_per_mm),
        pneumatics=d.pneumatics,
        valve=ValveFlow(d.valve_c_dm3_per_s_bar, d.valve_b, 1000.0 * d.tube_volume_cm3),
        step_s=d.step_ms / 1000.0)


def load_sequence(path: str | Path, arm: str | Path | None = None, *, engine=None):
    """Read a sequence YAML file, its arm (``arm`` overrides the file's ``arm:``) and
    its task, flattened to a checked plan; its target steps (if any) resolved to valve
    commands in the model :func:`load_arm` chooses (a run in another model resolves
    them again in that one).

    Returns
    -------
    LoadedSequence
        ``seq.plan`` (the steps, flattened), ``seq.arm`` (the loaded arm file),
        ``seq.task``, ``seq.duration_s``; give it to :func:`run_sequence`.

    Raises
    ------
    ConfigError
        ``file:line: field: message`` for anything wrong in either file, a sequence
        that flattens to more than 10^6 steps or lasts more than 7 days included
        (counted before it is expanded), a target step out of reach.
    """
    from .config.sequence import load_sequence as _load
    return _resolved_for(_load(str(path), None if arm is None else str(arm)), None, engine)


def _resolved_for(seq, model: str | None, engine=None):
    """``seq`` with its target steps resolved in ``model`` (the one a run simulates):
    itself when it has none or was resolved in that model already."""
    if not seq.targets:
        return seq
    from .inverse.steps import resolve_targets
    arm = build_arm_file(seq.arm, model, engine=engine)
    if arm.family_info.option == seq.resolved_model:
        return seq
    return resolve_targets(seq, arm)


def make_sim_backend(seq, arm=None, tick_hz: float = 100.0, geometry: bool = True,
                     model: str | None = None, dynamics=False, *, engine=None):
    """The simulated arm of a loaded sequence, with its task (a fresh task state), in
    ``model`` (``"c3"``, ``"3d"``; None: as :func:`load_arm` chooses), computed as
    ``engine`` says.  ``dynamics``: False (quasi-static), True (the arm file's
    ``dynamics:`` section) or a :class:`~modarm.arm.dynamics.DynamicsConfig`."""
    from .run.sim import SimBackend
    arm = arm if arm is not None else build_arm_file(seq.arm, model, engine=engine)
    task = None
    if seq.task is not None:
        task = type(seq.task)(seq.task.params)   # every run starts from the task's rest
    config = (dynamics_config(seq.arm) if dynamics is True else dynamics) if dynamics else None
    return SimBackend(arm, seq.arm.group_valve, task, tick_hz=tick_hz, geometry=geometry,
                      dynamics=config)


def make_serial_backend(seq, port: str | None = None, protocol: str | None = None,
                        baud: int | None = None):
    """Real valves over a serial port for a loaded sequence (``port``, ``protocol`` and
    ``baud`` override the arm file's ``hardware:`` section; its ``options`` go to the
    protocol's link).  Nothing is opened: the valve map is checked against the link
    (:meth:`~modarm.hw.serial_backend.SerialBackend.check_config`) and every refusal
    names the arm file's line (or the option) before any port is touched.

    Raises
    ------
    ConfigError
        ``file:line: field: message`` or ``--baud: ...``: no port, an unknown protocol,
        a baud rate outside 50 .. 4 000 000 Bd, a valve without a channel, a pin the
        board does not have, a proportional valve on an on/off protocol.
    """
    from .locations import error_at
    from .hw.serial_backend import SerialBackend
    spec = seq.arm.spec
    hw = spec.hardware
    url = port or (hw.port if hw else None)
    if url is None:
        raise ConfigError("no serial port: give --port or hardware.port in the arm file",
                          field="--port")
    if baud is not None:
        baud = checks.baud(baud, "--baud")
    elif hw is not None and not protocol:
        try:
            baud = checks.baud(hw.baud, "hardware.baud")
        except ConfigError as exc:
            raise error_at(spec, "hardware.baud", exc.detail) from None
    options = dict(hw.options) if hw is not None and not protocol else {}
    try:
        backend = SerialBackend(url, baud, protocol or (hw.protocol if hw else "firmata"),
                                **options)
    except ConfigError as exc:
        if protocol or hw is None or exc.file is not None:
            raise
        where_ = f"hardware.options.{exc.field}" if exc.field else "hardware.options"
        raise error_at(spec, where_, exc.detail) from None
    try:
        backend.check_config(seq.valves, spec.supply_mpa)
    except ConfigError as exc:
        raise (error_at(spec, exc.field, exc.detail) if exc.field else exc) from None
    return backend


def check_tick(seq, tick_hz: float, backend=None) -> None:
    """Ticks must be finer than the shortest step, or steps would fall between them, as
    fine as the backend's link needs (a heartbeat), and at most 1 kHz
    (:data:`modarm.checks.MAX_TICK_HZ`)."""
    tick_hz = checks.tick_hz(tick_hz)
    shortest = min(step.duration_s for step in seq.plan)
    if 1.0 / tick_hz > shortest + 1e-12:
        raise ConfigError(f"{tick_hz:g} Hz ticks are longer than the shortest step "
                          f"({shortest:g} s); use at least {1.0 / shortest:g} Hz", field="--tick-hz")
    if backend is None:
        return
    requirement = getattr(backend, "tick_requirement", None)
    need = requirement() if callable(requirement) else None
    if need is not None:
        period, reason = need
        if 1.0 / tick_hz >= period:
            raise ConfigError(f"{reason}, got {tick_hz:g} Hz", field="--tick-hz")


def run_sequence(seq, options=None, *, arm=None, sinks=(), engine=None):
    """Run a loaded sequence; return its :class:`~modarm.run.runlog.RunLog`.

    Parameters
    ----------
    seq : LoadedSequence or path
        From :func:`load_sequence` (a path is loaded with its own ``arm:``).
    options : RunOptions, optional
        How it runs (:class:`modarm.RunOptions`: the backend, fast or real time, the
        ticks, the model, dynamics, the run log, rerun, plots, progress, the serial
        port); None: simulated, fast, nothing written.
    arm : Arm, optional
        The simulated arm, already built (default: the sequence's arm file, in
        ``options.model``).
    sinks : sequence
        More observers (:class:`~modarm.run.backend.RunSink`, e.g.
        :class:`~modarm.run.trace.TraceSink` for the time series).
    engine : EngineOptions, optional
        How the simulated arm's numbers are computed (None: the process's defaults).

    Raises
    ------
    AbortedRun
        The run stopped early (after venting every valve; the log is complete up to
        the abort).
    ConfigError
        Bad input, found before anything is energised: every output path is tried
        first (a folder that does not exist, a folder where a file should go).
    OutputError
        An output could not be written at the end (the run log is then saved in the
        temporary folder and the message says where).
    """
    from .run.options import RunOptions
    from .run.runlog import RunLog
    from .run.sequencer import Sequencer
    opts = RunOptions() if options is None else options
    if not isinstance(opts, RunOptions):
        raise ConfigError(f"expected modarm.RunOptions, got {type(opts).__name__}", field="options")
    if isinstance(seq, (str, Path)):
        seq = load_sequence(seq, engine=engine)
    if arm is not None and not hasattr(arm, "model"):
        raise ConfigError(f"expected an Arm (modarm.load_arm) or None, got {type(arm).__name__}; "
                          f"for another arm file use load_sequence(SEQ, arm=PATH)", field="arm")
    opts.check()
    mode = opts.run_mode
    seq = _resolved_for(seq, opts.model, engine)   # target steps: in the model this run simulates
    check_plan(seq.plan, seq.valves)
    check_tick(seq, opts.tick_hz)
    _check_outputs(opts)
    # a second run on the same outputs is refused here, before anything is built or opened
    locks = checks.OutputLocks((("--json", opts.json_path), ("--rrd", opts.rrd),
                                ("--plots", opts.plots))).acquire()
    try:
        # Build the backend first: a bad port or arm fails before any file is opened, and
        # compiling the arm's energies (first run on a machine) is not counted as run time.
        control = getattr(seq, "control", None)
        if control is not None and not opts.simulated and not control.steps:
            control = None      # only a plant: section, which is simulation only
        if opts.simulated:
            if arm is None and control is not None and control.plant.materials:
                arm = plant_arm(seq, opts.model, engine=engine)
            be = make_sim_backend(seq, arm=arm, tick_hz=opts.tick_hz, model=opts.model,
                                  dynamics=opts.dynamics, engine=engine)
        else:
            be = make_serial_backend(seq, opts.port, opts.protocol, opts.baud)
        loop = None
        if control is not None:
            with single_threaded():   # the feedforward tables: many small solves
                loop = make_control_loop(seq, be, model=opts.model, engine=engine,
                                         progress=lambda: _progress(opts.progress, "feedforward", "solves"),
                                         mocap=opts.mocap)
        check_tick(seq, opts.tick_hz, be)
        all_sinks, trace = _run_sinks(seq, opts, sinks)
        log = RunLog(opts.json_path, mode)   # its wall clock starts here: set-up is not run time
        log.resolved = list(seq.resolved)   # the target steps' commands
        from .physics.materials import provenance_report
        log.materials_provenance = provenance_report(seq.arm.modules)
        if seq.task is not None:
            log.describe_task(seq.task.log_key, seq.task.progress_keys)
        all_sinks.insert(0, log)
        log.add_section("plant", _plant_section(be, opts, loop))
        if loop is not None:
            log.add_section("control", loop.control_section)
            log.add_section("signals", loop.signals_section)
            log.control_loop = loop
        if opts.simulated:   # the 3D shapes only for a sink that draws them (rerun)
            from .run.backend import wants_drawing
            be.geometry = wants_drawing(all_sinks)
        failed = True
        try:
            with single_threaded():
                Sequencer(seq.plan, be, all_sinks, mode, valves=seq.valves,
                          supply_mpa=seq.arm.spec.supply_mpa, tick_hz=opts.tick_hz,
                          max_lateness_s=seq.max_lateness_s, control=loop).run()
            failed = False
        finally:
            close = getattr(loop.source, "close", None) if loop is not None else None
            if close is not None:   # live motion capture: its thread and socket
                close()
            log.close()  # also on abort; the sequencer has closed it already (idempotent)
            task = getattr(be, "task", None)
            log.outcome = task.outcome() if task is not None else ""
            if trace is not None:   # an aborted run is plotted up to the abort
                _plot_run(log, trace, opts.plots, seq, failed)
    finally:
        locks.release()
    return log


def _plant_section(be, opts, loop):
    """The run log's ``plant``: which arm the run drove (in process, or behind a serial
    port: an emulated plant or real hardware), and what the link saw."""
    def section() -> dict:
        if opts.simulated:
            return {"kind": "simulated", "model": getattr(be.arm, "family", None),
                    "dynamics": bool(opts.dynamics)}
        doc = {"kind": "serial", **be.link_report()}
        if loop is not None:
            truth = getattr(loop.source, "has_truth", None)
            if truth is None and hasattr(loop.source, "sources"):
                truth = getattr(loop.source.sources[0], "has_truth", None)
            doc["reports_truth"] = bool(truth)
        if opts.mocap is not None:
            doc["mocap"] = opts.mocap
        return doc
    return section


def recover_run_log(journal, json_path=None):
    """Rebuild the JSON run log of a killed run from its journal (``modarm run --recover``).

    A run with a run log (``json_path``) keeps ``PATH.journal`` as it goes
    (:mod:`modarm.run.journal`); SIGKILL, the OOM killer or a power cut leave it behind.
    This writes the log it records (every step the run started, each completed one with
    its response; ``aborted`` says the run was killed; ``recovered_from`` names the
    journal) and removes the journal.

    Parameters
    ----------
    journal : path
        The journal (``run.json.journal``).
    json_path : path, optional
        Where the log goes (default: beside the journal, its name without ``.journal``).

    Returns
    -------
    RunLog
        The recovered log (``as_dict()`` is what was written).

    Raises
    ------
    ConfigError
        Not a journal, an output that cannot be written, or a run still writing it.
    """
    import os
    from .run.journal import SUFFIX
    from .run.runlog import RunLog
    journal = Path(os.fspath(journal))
    log = RunLog.from_journal(journal)
    if json_path is None:
        if not journal.name.endswith(SUFFIX) or journal.name == SUFFIX:
            raise ConfigError(f"'{journal}' does not end in {SUFFIX}: give --json PATH for the log",
                              field="--recover")
        json_path = journal.with_name(journal.name[:-len(SUFFIX)])
    checks.output_file(json_path, "--json")
    # the run that journals here holds the log's lock while it lives: a live one refuses
    with checks.OutputLocks((("--json", json_path),)):
        checks.write_atomically(json_path, json.dumps(log.as_dict(), indent=1), "the run log")
        journal.unlink()
    log.json_path = Path(json_path)
    return log


def _refuse_unsensed(seq, sensor: str, why: str) -> None:
    """A closed-loop step on hardware without a sensor it needs: refused before the
    first byte."""
    from .locations import error_at
    step = seq.control.steps[0]
    raise error_at(seq.spec, step.where, f"step '{step.name}' is closed-loop and needs sensor "
                   f"'{sensor}', {why}")


def plant_arm(seq, model: str | None = None, *, engine=None):
    """The simulated plant's arm of a sequence whose ``plant:`` names other materials
    (a file relative to the sequence, or a preset such as ``paper``): the arm file on
    those materials, the controller's model keeping the file's own."""
    from .config.arm_file import load_arm as _load_arm
    name = seq.control.plant.materials
    p = Path(name)
    rel = Path(seq.path).parent / p
    path = str(p if p.is_absolute() or not rel.is_file() else rel)
    return build_arm_file(_load_arm(seq.arm.path, materials=path), model, engine=engine)


def make_plant(arm, *, materials=None, sequence=None, model: str | None = None,
               dynamics=False, tick_hz: float = 100.0, faults=(), engine=None):
    """The simulated arm behind an emulated controller (``modarm emulate --plant``):
    give it to :class:`~modarm.hw.emulator.DeviceEmulator` (``plant=``).

    Parameters
    ----------
    arm : path or name
        The plant's arm file (its valve map's channels, its ``sensors:`` with their
        noise, bias and latency; each sensor wired to an input, docs/hardware.md).
    materials : path or name, optional
        The plant's materials instead of the arm file's (default: the sequence's
        ``plant: materials``, if any).
    sequence : path or name, optional
        A sequence whose ``plant:`` section the plant plays on its own clock (tip
        loads, sensor faults, the sensors' seed, its materials).
    model, dynamics, tick_hz, engine
        As for :func:`make_sim_backend`.
    faults : sequence of :class:`~modarm.control.sensors.SensorFault`
        More sensor faults (``--sensor-silent``, ``--sensor-freeze``).

    Raises
    ------
    ConfigError
        A bad file (at its line), a fault naming a sensor the arm file lacks.
    """
    from .config.arm_file import load_arm as _load_arm
    from .config.sequence import valve_specs
    from .hil.plant import Plant
    from .shipped import resolve
    path = resolve("arms", arm)
    spec = None
    if sequence is not None:
        seq = load_sequence(sequence, arm=path, engine=engine)
        spec = seq.control.plant if getattr(seq, "control", None) is not None else None
        if materials is None and spec is not None and spec.materials:
            # the sequence's plant on other materials (as in process): relative to it
            p = Path(spec.materials)
            rel = Path(seq.path).parent / p
            materials = str(p if p.is_absolute() or not rel.is_file() else rel)
    loaded = _load_arm(path, materials=None if materials is None else str(materials))
    names = {n for n, _, _ in loaded.sensors}
    for f in faults:
        if f.sensor not in names:
            raise ConfigError(f"unknown sensor '{f.sensor}' (the plant's: "
                              f"{', '.join(sorted(names)) or 'none'})", field="--sensor-silent")
    built = build_arm_file(loaded, model, engine=engine)
    config = (dynamics_config(loaded) if dynamics is True else dynamics) if dynamics else None
    return Plant(loaded, built, valve_specs(loaded), spec, tick_hz=tick_hz, dynamics=config,
                 faults=faults)


def make_control_loop(seq, backend, *, model: str | None = None, engine=None, progress=None,
                      mocap: str | None = None):
    """The closed loop of a sequence with control steps on ``backend``: the controller's
    model (the arm file in ``model``, its sensors bound to it), the estimator started on
    it, the controllers' tables (the inverse statics of ``inverse_pi``) computed, and on
    the simulated backend its sensors (seeded, with the plant's faults) and the plant's
    tip loads installed.  The sequencer drives it (``Sequencer(..., control=loop)``).
    ``progress``: ``() -> progress(done, total)`` or None, for the tables' bars.  On the
    serial backend the readings come from the controller's inputs (docs/hardware.md) and,
    with ``mocap`` (a ``--mocap`` spec), the ``markers`` sensors from live motion capture."""
    from .control.loop import ControlLoop
    from .control.model import ControlModel, Quantities
    from .control.sensors import SensorFault, SimulatedSensors
    plan = seq.control
    in_force: dict = {}
    for k, step in enumerate(seq.plan):   # the valves' states as the (resolved) plan sets them
        in_force.update(step.commands)
        cs = plan.step_at(k)
        if cs is not None:
            cs.fixed = {v: c for v, c in in_force.items() if v not in cs.valves}
    arm = build_arm_file(seq.arm, model, engine=engine)
    sensors = [cls(name, params) for name, cls, params in plan.sensors]
    cm = ControlModel(arm, seq.valves, seq.arm.group_valve, seq.arm.spec.supply_mpa, sensors)
    estimator = plan.estimator_cls(plan.estimator_params)
    if hasattr(backend, "sense"):
        # behind a serial port: the controller's inputs (an emulated plant's or a real
        # rig's); the plant's loads and faults are the plant's business, not ours
        from .hil.host import DeviceSensors
        from .hil.wiring import inputs_of
        wired = inputs_of(plan.sensors)
        for name, cls, _ in plan.sensors:
            if name not in wired and mocap is None:
                _refuse_unsensed(seq, name, f"a {cls.type_name} sensor, which no serial "
                                 "controller reads: give live motion capture (--mocap, "
                                 "docs/live-mocap.md)")
        if plan.estimator_cls.name == "truth":
            _refuse_unsensed(seq, "truth", "which only a simulated plant has: use the energy "
                             "estimator on hardware")
        device = DeviceSensors(backend, [s for s in plan.sensors if s[0] in wired])
        sensing = device
        if mocap is not None:
            import time as _time
            from .experiments.live import open_mocap
            from .hil.host import MergedReadings
            markers = [(n, c, p) for n, c, p in plan.sensors if n not in wired]
            live = open_mocap(mocap, [c(n, p) for n, c, p in markers],
                              arm_dir=Path(seq.arm.path).parent,
                              clock=lambda: backend.run_time(_time.monotonic()))
            sensing = MergedReadings(device, live)
        estimator.start(cm, device.truth)
        return ControlLoop(plan, cm, estimator, sensing, device.truth, progress)
    if not hasattr(backend, "sensing"):
        raise ConfigError(f"a closed loop needs a simulated or serial backend, got "
                          f"{type(backend).__name__}")
    cm.dynamic_plant = getattr(backend, "dynamics", None) is not None   # in motion, or not
    plant = plan.plant
    placed = [cls(name, params) for name, cls, params in plan.sensors]
    for s in placed:
        s.bind(backend.arm)
    sensing = SimulatedSensors(placed, plant.seed, [SensorFault(f.sensor, f.stops_at_s, f.nan_at_s,
                                                                f.freezes_at_s)
                                                    for f in plant.faults])
    backend.sensing = sensing

    def disturbance(t_s, loads):
        tq, f = plant.tip_loads(t_s)
        return loads.replace(torque_nmm=loads.torque_nmm + tq, force_n=loads.force_n + f) \
            if tq or f else loads
    backend.disturbance = disturbance
    plant_q = Quantities(backend.arm)

    def truth():
        t_s, _, x, _ = sensing.truth
        tq, f = plant.tip_loads(t_s)
        return {n: plant_q.value(n, x) for n in plant_q.all()}, tq, f
    estimator.start(cm, truth)
    return ControlLoop(plan, cm, estimator, sensing, truth, progress)


def control_summary(log, *, disturbance_s: float | None = None, band: float = 2.0,
                    last_s: float = 2.0) -> dict:
    """The closed loop's numbers of a run (what docs/control.md reports), from a run log
    (a :class:`~modarm.run.runlog.RunLog` or its JSON document).

    Returns
    -------
    dict
        ``control`` (the log's per-step entries); ``rms_last_deg``: RMS of truth − target
        over the last ``last_s`` seconds; ``estimated_load_nmm``: the mean estimated tip
        torque over them; with ``disturbance_s``, ``recovery``: ``back_within_s`` (from the
        disturbance until the true value stays within ``band`` of the target), its
        ``max_error`` and ``rms_error`` after it.
    """
    from .control.results import recovery, rms_over
    import numpy as np
    doc = log if isinstance(log, dict) else log.as_dict()
    s = doc.get("signals")
    if not s or not s["t_s"]:
        raise ConfigError("the run log has no closed-loop signals (no control step ran)")
    t = np.asarray(s["t_s"], float)
    end = float(t[-1])
    out = {"control": doc["control"], "rms_last_deg": rms_over(s, end - last_s),
           "estimated_load_nmm": float(np.mean(np.asarray(s["estimated_load"], float)[t >= end - last_s - 1e-9]))}
    if disturbance_s is not None:
        out["recovery"] = recovery(s, disturbance_s, band)
    return out


def _check_outputs(opts) -> None:
    """Every output path tried before the run; a missing plotting extra said now."""
    for option, path in (("--json", opts.json_path), ("--rrd", opts.rrd)):
        if path is not None:
            checks.output_file(path, option)
    if opts.plots is not None:
        checks.output_dir(opts.plots, "--plots")
        from .plots import require_matplotlib
        require_matplotlib()   # a missing extra is said before the run, not after it


def _run_sinks(seq, opts, sinks) -> tuple[list, object]:
    """The run's observers after the given ones: rerun, the plots' trace, progress;
    and the trace (None without plots)."""
    out: list = list(sinks)
    if opts.records:
        from .run.rerun_sink import RerunSink
        # a real-time run may last hours: no footer, whose manifest rerun keeps in memory
        out.append(RerunSink(opts.rrd, spawn=opts.spawn, connect_url=opts.connect,
                             recording_name=Path(seq.path).stem,
                             pmax_mpa=seq.arm.spec.supply_mpa or 0.4,
                             footer=opts.run_mode != "realtime"))
    trace = None
    if opts.plots is not None:
        from .run.trace import TraceSink
        trace = TraceSink()
        out.append(trace)
    if opts.run_mode == "realtime":   # warnings are not progress: --quiet keeps them
        from .run.console import WarningPrinter
        out.append(WarningPrinter())
    if opts.progress is not False:
        from .run.console import RunBar, StepPrinter
        out.append(StepPrinter() if opts.run_mode == "realtime"
                   else RunBar(seq.duration_s, show=opts.progress))
    return out, trace


def _plot_run(log, trace, plots, seq, failed: bool) -> None:
    from .errors import ModarmError
    from .plots import control_figures, run_figures
    try:
        log.figures = run_figures(trace.trace(), plots, title=Path(seq.path).stem)
        signals = log.as_dict().get("signals")
        if signals and signals["t_s"]:
            log.figures += control_figures(log.as_dict(), plots, title=Path(seq.path).stem)
    except ModarmError:
        if not failed:   # the abort says more than a figure that failed after it
            raise


def _progress(progress, desc: str, unit: str):
    """A progress argument of the API: None (a bar on a terminal after a second, the
    CLI's rule), False (none), True (a bar wherever stderr goes), or a callable."""
    if callable(progress):
        return progress
    if progress is False:
        return None
    from .progress import callback
    return callback(desc, unit, show=True if progress else None)


def run_study(materials=None, *, strut_length_mm: float = 130.0, contact_mm: float | None = None,
              pmax_mpa: float = 0.4, dp_mpa: float = 0.05, progress=None, check_3d: bool = True,
              json_path: str | Path | None = None, csv: str | Path | None = None,
              plots: str | Path | None = None, engine=None):
    """The paper's study of the 27 arrangements (``modarm study``).

    Parameters
    ----------
    materials : path, Materials or None
        A materials YAML file, loaded materials, or None (the packaged defaults).
    strut_length_mm, contact_mm : float, mm
        Strut length L and the strut contact distance (below L/4; None: the materials'
        ``module.contact_mm``, else 9).
    pmax_mpa, dp_mpa : float, MPa
        Highest pressure (at most 1) and the step (at most 1000 steps).
    progress : bool or callable, optional
        None: a bar on a terminal after a second; False: none; True: always; a
        callable is called ``progress(done, total, arrangement_name)``.
    check_3d : bool
        Check every state for stability in 3D (``modarm study`` without
        ``--no-stability``).
    json_path, csv, plots : path, optional
        Also write the study's JSON, its CSV and Figs. 6 and 7 (a folder), as
        ``modarm study --json --csv --plots`` do; every path is tried first.
    engine : EngineOptions, optional
        How the numbers are computed (:class:`modarm.physics.engine.EngineOptions`;
        None: the process's defaults).

    Returns
    -------
    StudyResult
        ``result.optimum`` (the arrangement the paper's rule picks and its mirror),
        ``result.results`` (per arrangement: ``end_psi_deg``, ``end_height_ratio``,
        ``height_change``, ``end_reason``, ``end_pressure``, ``stable_3d``);
        :func:`modarm.study.format_table` prints the CLI's table.

    Raises
    ------
    ConfigError
        A setting out of its bounds (named by its keyword), a bad materials file or an
        output path that cannot be written.
    """
    from . import study as _study
    for option, path in (("json_path", json_path), ("csv", csv)):
        if path is not None:
            checks.output_file(path, option)
    if plots is not None:
        checks.output_dir(plots, "plots")
        from .plots import require_matplotlib
        require_matplotlib()
    mats = _materials(materials)
    config = _study.StudyConfig(mats, strut_length_mm, mats.contact_mm if contact_mm is None else contact_mm,
                                pmax_mpa, dp_mpa)
    with single_threaded():
        res = _study.run_study(config, progress=_progress(progress, "study", "arrangement"),
                               check_3d=check_3d, engine=engine)
    if json_path is not None:
        checks.write_atomically(json_path, json.dumps(_study.to_json(res), indent=1) + "\n",
                                "the study JSON")
    if csv is not None:
        _study.write_csv(res, csv)
    if plots is not None:
        _study.write_plots(res, plots)
    return res


def _arm(arm, model: str | None = None, engine=None):
    """``arm`` as an Arm: loaded from a file in ``model``, or checked to be in ``model``
    and rebuilt with ``engine`` where other options are asked for."""
    from .physics import families
    if isinstance(arm, (str, Path)):
        return load_arm(arm, model, engine=engine)
    if not hasattr(arm, "model"):
        raise ConfigError(f"expected an Arm (modarm.load_arm) or an arm file, got "
                          f"{type(arm).__name__}", field="arm")
    if model is not None:
        try:
            wanted = families.get(model)
        except ConfigError as exc:
            raise ConfigError(exc.detail, field="model") from None
        if wanted.name != arm.family:
            raise ConfigError(f"this Arm is built in the {arm.family_info.option} model; load it "
                              f"with load_arm(PATH, model={model!r})", field="model")
    return arm if engine is None else arm.with_engine(engine)


def _loads(loads):
    from .arm.loads import NO_LOADS, Loads
    if loads is None:
        return NO_LOADS
    if not isinstance(loads, Loads):
        raise ConfigError(f"expected modarm.Loads, got {type(loads).__name__}", field="loads")
    return loads


def predict(arm, pressures: Mapping[str, float] | None = None, loads=None, *, engine=None):
    """The resting pose and the loaded state of ``arm`` (the two states ``modarm arm``
    reports): ``(rest, loaded)`` ArmStates.  ``loads``: a :class:`~modarm.arm.Loads`
    (None: gravity only); ``engine``: :class:`~modarm.physics.engine.EngineOptions`
    (None: the arm's own).  :func:`solve` gives the same as a typed result, in the
    CLI's conventions."""
    from .arm.statics import predict as _predict
    return _predict(_arm(arm, engine=engine), pressures, _loads(loads))


# ---------------------------------------------------------------- typed arm results
@dataclass(frozen=True)
class ModuleResult:
    """One module of a solved arm, as ``modarm arm`` reports it.

    Attributes
    ----------
    name, type : str
    psi_deg : float
        Twist ψ, deg, from the analytic rest shape (the module's own coordinate).
    psi_from_rest_deg : float
        Twist from the resting pose (zero pressure, same gravity, no tip load), deg.
    height_mm : float
    height_ratio : float
        Height over the analytic rest height h0.
    bend_deg : float or None
        Bending of the module's axis (a model whose modules bend: 3D), deg; None in the
        C3 model.
    outputs : dict of str to float
        The type's own outputs (``aperture_mm``, ``grip_force_n``, a plugin's).
    r1_mm, r2_mm : float
        The C3 coordinates r1 and r2 (measured on the A struts in the 3D model), mm.
    bend_direction_deg : float or None
        Which way the module leans, deg about the base z axis (0 when it does not bend);
        None where ``bend_deg`` is.
    """

    name: str
    type: str
    psi_deg: float
    psi_from_rest_deg: float
    height_mm: float
    height_ratio: float
    bend_deg: float | None
    outputs: Mapping[str, float]
    r1_mm: float = math.nan
    r2_mm: float = math.nan
    bend_direction_deg: float | None = None

    def as_dict(self) -> dict:
        """The module's entry of ``modarm arm --json``'s ``modules``."""
        entry = {"name": self.name, "type": self.type, "psi_deg": self.psi_deg,
                 "height_mm": self.height_mm, "psi_from_rest_deg": self.psi_from_rest_deg,
                 "height_ratio": self.height_ratio, "r1_mm": self.r1_mm, "r2_mm": self.r2_mm}
        if self.bend_deg is not None:
            entry["bend_deg"] = self.bend_deg
            entry["bend_direction_deg"] = self.bend_direction_deg
        entry.update(self.outputs)
        return entry


@dataclass(frozen=True)
class TipPose:
    """Where the tip is and how it has turned, in the CLI's convention.

    Attributes
    ----------
    rotation_deg : float
        Its rotation about the fixed arm axis **from the resting pose** (zero pressure,
        the same gravity, no tip load): ``modarm arm``'s "tip rotation", JSON
        ``tip.rotation_deg``.  ``ArmState.tip_rotation_abs_deg`` of the loaded state
        minus that of the resting one.
    rotation_abs_deg : float
        The same rotation from the *analytic* rest shape (no gravity):
        ``ArmState.tip_rotation_abs_deg`` (Σψ in the C3 model).
    rest_rotation_deg : float
        The resting pose's own ``rotation_abs_deg`` (the hanging arm rests a little
        twisted: the thread pattern is chiral).
    twist_deg : float
        Its turn about its own normal, from the resting pose (equal to
        ``rotation_deg`` while the tip stays on the axis; ``ArmState.tip_twist_deg`` is
        the same from the analytic rest shape).
    position_mm, rest_position_mm, position_world_mm : tuple of 3 floats
        Tip centroid in the base frame (loaded, resting) and in the world frame.
    orientation : tuple of 3 tuples
        Rotation matrix of the tip frame, base frame, rows.
    """

    rotation_deg: float
    rotation_abs_deg: float
    rest_rotation_deg: float
    twist_deg: float
    position_mm: tuple[float, float, float]
    rest_position_mm: tuple[float, float, float]
    position_world_mm: tuple[float, float, float]
    orientation: tuple[tuple[float, float, float], ...]

    def as_dict(self) -> dict:
        """``modarm arm --json``'s ``tip``."""
        return {"rotation_deg": self.rotation_deg, "rotation_abs_deg": self.rotation_abs_deg,
                "rest_rotation_deg": self.rest_rotation_deg, "twist_deg": self.twist_deg,
                "position_mm": list(self.position_mm), "rest_position_mm": list(self.rest_position_mm),
                "position_world_mm": list(self.position_world_mm),
                "orientation": [list(row) for row in self.orientation]}


#: the keys of a module's JSON entry that are not its type's own outputs
_MODULE_KEYS = {"name", "type", "psi_deg", "height_mm", "psi_from_rest_deg", "height_ratio",
                "r1_mm", "r2_mm", "bend_deg", "bend_direction_deg"}


def _module_results(arm, rest, state) -> tuple[ModuleResult, ...]:
    c3 = [mm.c3_coords(q) for mm, q in zip(arm.model.modules, state.q)]
    c3_rest = [mm.c3_coords(q) for mm, q in zip(arm.model.modules, rest.q)]
    bends = arm.model.kinematics.bends(state.x) if arm.family_info.bends else None
    out = []
    for k, (m, q, psi, h, own, q0) in enumerate(zip(arm.modules, c3, state.psi_deg, state.height_mm,
                                                    state.outputs, c3_rest)):
        bend = direction = None
        if bends is not None:
            angle, lean = bends[k]
            bend = math.degrees(angle)
            direction = math.degrees(math.atan2(lean[1], lean[0])) if angle > 1e-12 else 0.0
        out.append(ModuleResult(
            m.name, m.type_name, psi, psi - math.degrees(q0[7]), h, h / m.rest.height, bend,
            {key: float(v) for key, v in own.items() if key not in _MODULE_KEYS},
            float(q[0]), float(q[3]), direction))
    return tuple(out)


def _tip_pose(arm, rest, state) -> TipPose:
    import numpy as np
    R = np.asarray(state.tip_orientation, float)
    return TipPose(state.tip_rotation_abs_deg - rest.tip_rotation_abs_deg, state.tip_rotation_abs_deg,
                   rest.tip_rotation_abs_deg, state.tip_twist_deg - rest.tip_twist_deg,
                   tuple(float(v) for v in state.tip_position_mm),
                   tuple(float(v) for v in rest.tip_position_mm),
                   tuple(float(v) for v in arm.to_world(state.tip_position_mm)),
                   tuple(tuple(float(v) for v in row) for row in R))


@dataclass(frozen=True)
class ArmResult:
    """What ``modarm arm`` reports, typed: :func:`solve`'s result.

    Attributes
    ----------
    arm : Arm
    rest, state : ArmState
        The resting pose and the loaded state (the raw solver results).
    modules : tuple of ModuleResult
        Base to tip.
    tip : TipPose
    gripper_aperture_mm : float or None
    stability : dict or None
        The 3D check (``stable_3d``, ``min_eigenvalue``, ``grad_norm_n``, the softest
        ``mode``, ``lateral_stiffness_n_per_mm``), when asked and possible.
    pressures : mapping of str to float
        The pressures asked for, MPa by ``module.group``.
    loads : Loads
        The loads asked for.
    check : StabilityReport or None
        The whole 3D check (where an unstable state settles, or why there is none), when
        asked (:mod:`modarm.arm.report`).
    modes : tuple of dict
        The natural modes, when asked (``frequency_hz``, ``kind``, ``vertex_motion_mm``,
        ``shape``: the motion in the arm's coordinates).
    """

    arm: object
    rest: object
    state: object
    modules: tuple[ModuleResult, ...]
    tip: TipPose
    gripper_aperture_mm: float | None
    stability: Mapping | None
    pressures: Mapping[str, float] = field(default_factory=dict)
    loads: object = None
    check: object = field(default=None, repr=False)
    modes: tuple = field(default=(), repr=False)

    @property
    def psi_deg(self) -> list[float]:
        """ψ per module, deg (from the analytic rest shape), base to tip."""
        return [m.psi_deg for m in self.modules]

    @property
    def height_mm(self) -> list[float]:
        return [m.height_mm for m in self.modules]

    def state_document(self) -> dict:
        """The state's part of the document: ``model``, ``modules``, ``tip``,
        ``gripper_aperture_mm``, ``loads``, ``solver`` (``modarm inverse --json``'s
        ``state``)."""
        from .physics.materials import provenance_report
        loads, state = _loads(self.loads), self.state
        return {
            "model": self.arm.family_info.option,
            "modules": [m.as_dict() for m in self.modules],
            "tip": self.tip.as_dict(),
            "gripper_aperture_mm": self.gripper_aperture_mm,
            "loads": {"pressures_mpa": dict(self.pressures), "torque_nmm": loads.torque_nmm,
                      "force_n": loads.force_n, "gravity": loads.gravity,
                      "mounting": self.arm.mounting_name, **loads.tip_report()},
            "solver": {"grad_norm_n": state.eq.grad_norm, "min_eig": state.eq.min_eig,
                       "status": state.eq.status, "snaps": state.snaps},
            "materials_provenance": provenance_report(self.arm.modules),
        }

    def as_dict(self) -> dict:
        """The document ``modarm arm --json`` writes (docs/schemas.md, ``modarm.arm``)."""
        from . import __version__
        doc = {"schema": ARM_SCHEMA, "modarm_version": __version__, **self.state_document()}
        doc["arm"] = self.arm.name
        if self.check is not None:
            doc.update(self.check.as_dict(self.arm))
        if self.modes:
            doc["modes"] = [{k: v for k, v in m.items() if k != "shape"} for m in self.modes]
        return doc

    def summary(self) -> str:
        """The text ``modarm arm`` prints."""
        from .arm.report import summary_lines
        return "\n".join(summary_lines(self.arm, self.as_dict(), gravity=_loads(self.loads).gravity))

    def write_json(self, path: str | Path) -> None:
        """Write :meth:`as_dict` (``modarm arm --json``)."""
        checks.output_file(path, "path")
        checks.write_atomically(path, json.dumps(self.as_dict(), indent=1) + "\n", "the arm JSON")

    def write_rrd(self, path: str | Path) -> None:
        """A rerun recording of the resting (t = 0 s) and the loaded (t = 1 s) arm, then
        each natural mode (when asked) swinging once a second from t = 2 s
        (``modarm arm --rrd``)."""
        checks.output_file(path, "path")
        _write_arm_rrd(path, self.arm, self.rest, self.state, dict(self.pressures),
                       self.arm.name, self.modes)


def shipped_files(kinds=None) -> dict:
    """What is shipped with modarm, by the names every function and command takes
    (``modarm list``): ``{kind: [(name, path, description), ...]}`` for the kinds
    ``arms``, ``sequences``, ``designs``, ``recordings``, ``materials`` (the tester
    examples) and ``presets`` (the materials presets, ``--materials paper``); ``kinds``
    a list of some of them (None: all)."""
    from .config.materials import PRESETS, preset_path
    from .shipped import KINDS, catalogue
    known = (*KINDS, "presets")
    for kind in kinds or ():
        if kind not in known:
            raise ConfigError(f"unknown kind {kind!r} (choose from {', '.join(known)})", field="KIND")
    out = catalogue()
    presets = []
    for name in sorted(PRESETS):
        path = preset_path(name)
        first = next((line.lstrip("# ").strip() for line in
                      path.read_text(encoding="utf-8").splitlines() if line.startswith("#")), "")
        presets.append((name, str(path), first))
    out["presets"] = presets
    return {k: out[k] for k in (kinds or known)}


#: ``modarm arm --json``'s schema (docs/schemas.md)
ARM_SCHEMA = "modarm.arm/1"


def arm_result(arm, rest, state, pressures: Mapping[str, float] | None = None, loads=None, *,
               check=None, modes: tuple = ()) -> ArmResult:
    """The typed result of a resting pose and a loaded state of ``arm`` (what
    :func:`solve` returns; ``check``: a :class:`~modarm.arm.report.StabilityReport`)."""
    mods = _module_results(arm, rest, state)
    aperture = next((o["aperture_mm"] for o in state.outputs if "aperture_mm" in o), None)
    return ArmResult(arm, rest, state, mods, _tip_pose(arm, rest, state), aperture,
                     None if check is None else check.stability_dict(), dict(pressures or {}),
                     _loads(loads), check, tuple(modes))


def solve(arm, pressures: Mapping[str, float] | None = None, loads=None, *,
          stability: bool = False, model: str | None = None, modes: int = 0, dynamics=None,
          engine=None) -> ArmResult:
    """What an arm does under pressures and loads: ``modarm arm``, as a call.

    The loads are applied quasi-statically from the resting pose (zero pressure, the
    same gravity, no tip load), as the real arm's valves fill; the result is in the
    CLI's conventions (:class:`TipPose`: rotations from the resting pose).

    Parameters
    ----------
    arm : Arm or path
        From :func:`load_arm` (or an arm YAML file, loaded in ``model``).
    pressures : mapping of str to float, MPa
        By ``module.group`` (``"torsion_1.twist+"``); others 0.  Each must be a finite
        number in 0 .. its valve's limit; an unknown group is a ConfigError listing
        the groups.
    loads : Loads, optional
        :class:`modarm.Loads`: the tip torque about the fixed axis (``torque_nmm``,
        positive in the sense of a positive twist: a load resisting ``twist+`` is
        negative), the axial tip force (``force_n``, positive pulling the tip away from
        the base), ``gravity``, the module types' run-time parameters (``extra``), the
        3D model's vectors (``force_vec``, ``torque_vec``) and holds (``hold_lateral``,
        ``hold_stiffness``, ``hold_angle_deg``).  None: gravity only.
    stability : bool
        Also check the state for stability in 3D (``modarm arm`` does by default).
    model : {"c3", "3d"}, optional
        The model to load a file in, or the one an Arm given must be in.
    modes : int
        Also the ``modes`` lowest natural frequencies and mode shapes at the state
        (``modarm arm --modes N``; from the energy's Hessian and the mass matrix,
        docs/dynamics.md): ``result.modes``, the JSON's ``modes``.
    dynamics : DynamicsConfig, optional
        The masses' split for ``modes`` (default: the defaults of an arm file's
        ``dynamics:`` section; :func:`dynamics_config` gives a file's).
    engine : EngineOptions, optional
        How the numbers are computed (:mod:`modarm.physics.engine`; None: the
        process's defaults, or the Arm's own).

    Returns
    -------
    ArmResult

    Raises
    ------
    ConfigError
        Bad input: an unknown group, a pressure out of range or NaN, a non-finite load.
    LoadPathError
        No stable equilibrium on the way to the loads (a SolverError: the message says
        how far it got and what the last stable state's softest 3D mode is).
    """
    from .arm.report import explain_lost, stability_report
    from .arm.statics import predict as _predict
    from .arm.statics import resting
    from .errors import LoadPathError
    arm, loads = _arm(arm, model, engine), _loads(loads)
    with single_threaded():
        try:
            rest, state = _predict(arm, pressures, loads)
        except LoadPathError as exc:
            # the pressures first, then the tip loads: the limit is the pressurised
            # arm's, the same for every load beyond it (or the loads are reached so)
            state, why = explain_lost(arm, pressures, loads, exc)
            if state is None:
                raise LoadPathError(why, fraction=exc.fraction, last=exc.last) from None
            rest = resting(arm, loads)
        check = stability_report(arm, state) if stability else None
        found = ()
        if modes:
            from .arm.dynamics import modes_report
            found = tuple(modes_report(arm, state, int(modes), dynamics))
    return arm_result(arm, rest, state, pressures, loads, check=check, modes=found)


#: a mode drawn in the recording: its largest vertex motion (mm), frames per swing
MODE_AMPLITUDE_MM, MODE_FRAMES = 10.0, 24


def _write_arm_rrd(path, arm, rest, state, pressures, name, modes=()) -> None:
    """t = 0 s the resting pose, t = 1 s the loaded state; then mode k (k = 0, 1, ...)
    swings once over t = 2 + k .. 3 + k s at 10 mm largest vertex motion, its frequency
    and kind logged as a message at its start."""
    from .arm.drawing import drawing
    from .arm.statics import state_of
    from .run.rerun_sink import RerunSink
    from .telemetry import ModuleTelemetry, Telemetry
    sink = RerunSink(str(path), recording_name=f"modarm arm {name}")
    frames = [(0.0, rest), (1.0, state)]
    for k, m in enumerate(modes):
        sink.message(2.0 + k, f"mode {k + 1}: {m['frequency_hz']:.3f} Hz, {m['kind']}")
        for j in range(MODE_FRAMES + 1):
            a = MODE_AMPLITUDE_MM * math.sin(2 * math.pi * j / MODE_FRAMES)
            frames.append((2.0 + k + j / MODE_FRAMES,
                           state_of(arm, state.x + a * m["shape"], state.params)))
    for t, st in frames:
        sink.state(t, Telemetry(
            modules=tuple(ModuleTelemetry(m.name, p, h)
                          for m, p, h in zip(arm.modules, st.psi_deg, st.height_mm)),
            tip_rotation_deg=st.tip_rotation_abs_deg - rest.tip_rotation_abs_deg,
            tip_position_mm=st.tip_position_mm, tip_orientation=st.tip_orientation,
            drawing=drawing(arm, st, pressures if st is not rest else {})))
    sink.close()


def load_design_spec(path: str | Path):
    """Read and check a design sweep's SPEC file (``modarm explore``, docs/explore.md);
    a name that is not a file may be a shipped SPEC (``thread_length.yaml``).

    Returns
    -------
    Sweep
        ``sweep.designs`` are the designs in order, each with its id.

    Raises
    ------
    ConfigError
        ``file:line: field: message`` for anything wrong, a design the model cannot take
        included.
    """
    from .sweep.spec import find_spec, load_spec
    return load_spec(find_spec(str(path)))


def explore(spec, *, out: str | Path | None = None, workers: int | None = None, scheduler=None,
            resume: bool = False, limit: int | None = None, batch: int | None = None,
            csv: str | Path | None = None, json_path: str | Path | None = None,
            plots: str | Path | None = None, progress: bool | None = None,
            scheduler_timeout: float = 10.0, engine=None):
    """A design sweep (``modarm explore``): every design's study on this process, a local
    pool of processes or a Dask cluster; rows written as they arrive.

    Parameters
    ----------
    spec : path or Sweep
        The SPEC file (:func:`load_design_spec`), or a loaded one.
    out : path, optional
        The results file, Parquet (default ``<spec name>.parquet``).
    workers : int, optional
        Local worker processes (default: the usable cores; 1: in this process).
    scheduler : str or distributed.Client, optional
        A Dask scheduler address (``tcp://host:8786``) or a client (``modarm[cluster]``).
    resume : bool
        Keep the rows of an interrupted run of the same SPEC and compute the rest.
    limit, batch : int, optional
        Only the first ``limit`` designs; designs per task.
    csv, json_path, plots : path, optional
        The rows as CSV; the summary (best design per criterion, Pareto set) as JSON;
        the figures' folder (matplotlib).
    progress : bool, optional
        A tqdm bar on stderr (default: when stderr is a terminal).
    engine : EngineOptions, optional
        How every design's numbers are computed (None: each worker's defaults; a
        design whose graph few designs share is never compiled).

    Returns
    -------
    ExploreResult
        ``rows`` (one dict per design × arrangement), ``out``, counts and timing;
        :func:`modarm.sweep.summary` of it is the JSON summary.

    Raises
    ------
    ConfigError
        A bad SPEC or option.
    Interrupted
        Ctrl-C or a failed worker: the rows done are kept; ``resume=True`` continues.
    """
    import json

    from .sweep import explore as _explore
    from .sweep.summary import summary
    from .sweep.spec import Sweep
    sweep = spec if isinstance(spec, Sweep) else load_design_spec(spec)
    for option, path in (("--json", json_path),):
        if path is not None and not Path(path).parent.is_dir():
            raise ConfigError(f"folder '{Path(path).parent}' does not exist (for {path})", field=option)
    with single_threaded():
        res = _explore(sweep, out if out is not None else f"{sweep.name}.parquet", workers=workers,
                       scheduler=scheduler, resume=resume, limit=limit, batch=batch, csv=csv,
                       progress=progress, scheduler_timeout=scheduler_timeout, numerics=engine)
    if json_path is not None:
        with open(json_path, "w") as fh:
            json.dump(summary(res), fh, indent=1)
            fh.write("\n")
    if plots is not None:
        from .sweep.plots import explore_figures
        explore_figures(res.sweep, res.rows, plots)
    return res


__all__ = ["load_arm", "load_sequence", "run_sequence", "run_study", "predict", "solve",
           "ArmResult", "ModuleResult", "TipPose", "make_sim_backend",
           "make_serial_backend", "check_tick", "load_design_spec", "explore"]


# ---------------------------------------------------------------- experiments (issue 10)
def load_recording(path: str | Path, fmt: str | None = None, mapping: str | Path | None = None):
    """A motion-capture recording (generic CSV, Motive CSV or C3D; ``fmt`` csv | motive |
    c3d, default from the file) as a :class:`modarm.experiments.recording.Recording`,
    markers mapped to vertices by ``mapping`` (a YAML file) where the format needs it.
    ``path`` may name a recording shipped with modarm (``"torsion_up_down"``)."""
    from .experiments.recording import read_recording
    return read_recording(path, fmt, mapping)


def analyse_recording(recording, settings=None, *, arrangement=None, materials=None, progress=None):
    """Torsion and height per frame of a recording (``modarm mocap``): a
    :class:`modarm.experiments.mocap.MocapResult`.  ``arrangement`` (a name or an
    Arrangement) adds the model's curve; ``materials`` a path, a Materials or None."""
    from .experiments.mocap import MocapSettings, analyse
    from .experiments.module import arrangement_arg
    arr = arrangement_arg(arrangement) if isinstance(arrangement, str) else arrangement
    with single_threaded():
        return analyse(recording, settings or MocapSettings(), arrangement=arr,
                       materials=_materials(materials),
                       progress=_progress(progress, "estimating frames", "frame"))


def calibrate(data, arrangement, fit, *, materials=None, strut_length_mm: float = 130.0,
              progress=None):
    """Fit design parameters (``fit``: names such as ``thread.scale``, ``muscle.a``; with
    hysteretic materials and data on both branches ``thread.hysteresis_scale``) to
    measured points (``data``: paths of ``modarm mocap`` JSON, CSV files of points with
    the columns ``pressure_mpa`` and ``psi_deg`` and/or ``height_ratio`` (optionally
    ``branch``), recordings or shipped recordings' names, or loaded data sets) with one
    CasADi NLP (``modarm calibrate``): a :class:`modarm.experiments.calibrate.Fit`
    (``identifiable``, ``identified``, ``std_error_why``: docs/experiments.md)."""
    from .experiments.calibrate import calibrate as run, load_dataset
    from .experiments.module import arrangement_arg
    arr = arrangement_arg(arrangement) if isinstance(arrangement, str) else arrangement
    mats = _materials(materials)
    with single_threaded():
        sets = [load_dataset(d, arr, materials=mats) if isinstance(d, (str, Path)) else d for d in data]
        return run(sets, list(fit), mats, strut_length_mm=strut_length_mm,
                   progress=_progress(progress, "calibrating", "stage"))


def _materials(materials):
    from .config.materials import default_materials, load_materials
    from .physics.materials import Materials
    if materials is None:
        return default_materials()
    return materials if isinstance(materials, Materials) else load_materials(materials)


def synthetic_recording(arm, pressures=None, *, module: str | None = None, group: str | None = None,
                        frames_per_level: int = 5, noise_mm: float = 0.2, missing: float = 0.0,
                        frame_noise=None, seed: int = 0, rate_hz: float = 100.0,
                        marker_offset_mm: float = 23.5, out: str | Path | None = None,
                        command: str | None = None):
    """A recording made from the model (``modarm mocap --synthetic ARM.yaml -o REC.csv``):
    one module of an arm file (a path or a shipped arm's name) alone, one of its groups
    pressurised along ``pressures`` (MPa; default 0 up to the group's limit and back in
    0.05 MPa steps), ``frames_per_level`` frames each, a random rigid motion per frame,
    ``noise_mm`` rms 3D noise per marker (``frame_noise``: {frame: mm} more on some),
    ``missing`` the fraction of frames losing one or two random markers.  With ``out``
    the recording (``.csv`` generic, ``.c3d``) and its truth (``REC.truth.json``) are
    written.  Returns a :class:`modarm.experiments.synthetic.Synthetic` (``recording``,
    ``truth``, ``made_of``; :func:`modarm.experiments.synthetic.truth_json`)."""
    from .experiments.synthetic import from_arm, write
    with single_threaded():
        syn = from_arm(arm, module=module, group=group, pressures=pressures,
                       frames_per_level=frames_per_level, noise_mm=noise_mm, dropout=missing,
                       frame_noise=frame_noise, seed=seed, rate_hz=rate_hz,
                       marker_offset_mm=marker_offset_mm, command=command)
    if out is not None:
        write(syn, out)
    return syn


__all__ += ["load_recording", "analyse_recording", "calibrate", "synthetic_recording"]


# ---------------------------------------------------------------- inverse statics (issue 13)
def solve_inverse(arm, targets, loads=None, *, model: str | None = None, use=None, fixed=None,
                  proportional: bool | None = None, tolerance_deg: float = 0.1,
                  tolerance_mm: float = 0.5, engine=None):
    """The valve commands that bring the tip of the arm in ``arm`` to ``targets`` under a
    tip load (``modarm inverse``, docs/inverse.md).

    Parameters
    ----------
    arm : path or LoadedArm
        An arm YAML file (its valve map is needed: :func:`load_arm` gives the physics only).
    targets : mapping or Targets
        ``{"tip.rotation_deg": deg, "tip.position_mm": [x, y, z]}``: the tip's rotation
        about the fixed arm axis from the resting pose (as ``modarm arm``'s
        ``tip.rotation_deg``) and its position in the base frame (``tip.position_mm``).
    loads : Loads, optional
        The loads the arm holds (:class:`modarm.Loads`: ``torque_nmm`` about the arm
        axis, the axial ``force_n``, as ``modarm arm``'s; ``gravity``); None: gravity only.
    model : {"c3", "3d"}, optional
        Default: as :func:`load_arm` chooses.
    use : sequence of str, optional
        The valves (ids or ``module.group``) the solve may set; default all not fixed.
    fixed : mapping, optional
        Valve (id or ``module.group``) -> ``on``/``off``/MPa, kept as given.
    proportional : bool, optional
        Solve every valve as proportional (True) or on/off (False) instead of as the arm
        file says (``proportional: true``).
    tolerance_deg, tolerance_mm : float
        Within these the target counts as reached.
    engine : EngineOptions, optional
        How the numbers are computed (None: the process's defaults).

    Returns
    -------
    InverseResult
        ``valves`` (a command per valve), ``pressures_mpa`` (per group), ``state`` (the
        forward-verified ArmState), ``misfit``, ``reachable`` (False: ``state`` is the
        nearest found), ``message``, ``as_dict()`` (the JSON).

    Raises
    ------
    ConfigError
        A bad arm file, target, valve or value.
    SolverError
        No stable state under the loads.
    """
    from .config.arm_file import LoadedArm, load_arm as _load
    from .config.sequence import valve_specs
    from .inverse import Targets, inverse_statics, valve_commands
    if not isinstance(arm, (LoadedArm, str, Path)):
        raise ConfigError(f"expected an arm file or a loaded arm file (its valve map is needed), "
                          f"got {type(arm).__name__}", field="arm")
    loaded = arm if isinstance(arm, LoadedArm) else _load(str(arm))
    targets = Targets.of(targets, tolerance_deg=tolerance_deg, tolerance_mm=tolerance_mm)

    def valve_id(key, option):
        vid = key if key in loaded.spec.valves else loaded.group_valve.get(key)
        if vid is None:
            raise ConfigError(f"unknown valve '{key}' (known: {', '.join(loaded.spec.valves)})",
                              field=option)
        return vid
    valves = valve_specs(loaded)
    supply = loaded.spec.supply_mpa
    fixed_ids = {valve_id(k, "--fix"): v for k, v in (fixed or {}).items()}
    fixed_cmds = valve_commands(valves, fixed_ids, supply, field="--fix")
    use_ids = None if use is None else [valve_id(k, "--use") for k in use]
    built = build_arm_file(loaded, model, engine=engine)
    with single_threaded():
        return inverse_statics(built, valves, supply, targets, _loads(loads), fixed=fixed_cmds,
                               use=use_ids, proportional=proportional)


__all__ += ["solve_inverse"]


# ---------------------------------------------------------------- MuJoCo export (issue 27)
def _export_arm(arm, materials, dynamics):
    """(3D Arm, DynamicsConfig, source path) of an arm file, a loaded one or an Arm, with
    every module's materials replaced by ``materials`` (a path or Materials) if given."""
    import dataclasses

    from .arm.dynamics import DynamicsConfig
    from .config.arm_file import LoadedArm, load_arm as _load
    from .module import ModuleContext, probe_terms
    if isinstance(arm, (str, Path)):
        arm = _load(str(arm))
    if isinstance(arm, LoadedArm):
        loaded = arm
        if materials is not None:
            mats = _materials(materials)
            modules = [type(m)(ModuleContext(m.name, mats), m.params) for m in loaded.modules]
            for m in modules:
                probe_terms(m)
            loaded = dataclasses.replace(loaded, modules=modules)
        return build_arm_file(loaded, "3d"), dynamics or dynamics_config(loaded), loaded.path
    if not hasattr(arm, "model"):
        raise ConfigError(f"expected an arm file, a loaded arm file or an Arm, got "
                          f"{type(arm).__name__}", field="arm")
    if materials is not None:
        raise ConfigError("materials: give the arm file (an Arm is built with its materials)",
                          field="materials")
    return arm.in_family("full3d"), dynamics or DynamicsConfig(), None


def _tip_loads(loads):
    """modarm's :class:`Loads` as the export's TipLoads: the scalar torque about the fixed
    arm axis, the axial force with the dead force (base frame), the couple, the hold on
    the axis; gravity is the export's own switch (the mounting's, in the XML)."""
    import numpy as np

    from .export.mjcf import TipLoads
    loads = _loads(loads)
    if loads.extra or loads.hold_stiffness:
        raise ConfigError("MuJoCo export: a module type's run-time parameters or an object held "
                          "in torsion are not exported (docs/export.md)", field="loads")
    force = np.zeros(3) if loads.force_vec is None else np.asarray(loads.force_vec, float).reshape(3)
    force = force + np.array([0.0, 0.0, float(loads.force_n)])
    couple = np.zeros(3) if loads.torque_vec is None else np.asarray(loads.torque_vec, float).reshape(3)
    return TipLoads(tuple(float(v) for v in force), tuple(float(v) for v in couple),
                    float(loads.torque_nmm), float(loads.hold_lateral))


def export_mjcf(arm, path: str | Path | None = None, *, pressures: Mapping[str, float] | None = None,
                materials=None, loads=None, dynamics=None) -> str:
    """The arm as MuJoCo's XML (``modarm export ARM --format mjcf -o PATH``,
    docs/export.md); MuJoCo is not needed.

    Parameters
    ----------
    arm : path, LoadedArm or Arm
        An arm file (its ``dynamics:`` gives the masses' split), loaded or not, or an Arm.
    path : path, optional
        Where to write the XML (tried before anything is computed).
    pressures : mapping, MPa
        By ``module.group``: the controls of the XML's keyframe ``pressures``.
    materials : path or Materials, optional
        Every module's materials instead of the arm file's.
    loads : Loads, optional
        The tip loads, as :func:`solve`'s (``torque_nmm``, ``force_n``, ``torque_vec``,
        ``force_vec``, ``hold_lateral``: N·mm, N, base frame, N/mm), written to the
        model's ``custom`` numerics (applied by ``modarm.export.mujoco.attach``).
    dynamics : DynamicsConfig, optional
        Instead of the arm file's ``dynamics:``.

    Returns
    -------
    str
        The XML.

    Raises
    ------
    ConfigError
        Bad input, or a module MuJoCo cannot be given (a measured muscle table, an
        added torsional spring, a type's own energy terms).
    """
    from .export.mjcf import mjcf
    if path is not None:
        checks.output_file(path, "path")
    built, dyn, _ = _export_arm(arm, materials, dynamics)
    xml = mjcf(built, pressures=pressures, dynamics=dyn,
               loads=_tip_loads(loads))
    if path is not None:
        checks.write_atomically(path, xml, "the MuJoCo XML")
    return xml


def check_export(arm, *, pressures: Mapping[str, float] | None = None, materials=None,
                 loads=None, modes: int = 4, dynamics=None,
                 json_path: str | Path | None = None, progress=None):
    """The cross-engine check (``modarm export ARM --check``, docs/export.md): the arm
    solved by modarm's 3D model and by MuJoCo (the exported model, its exact laws
    attached) under the same pressures, gravity and tip loads, and compared.

    Parameters
    ----------
    arm, pressures, materials, loads, dynamics
        As :func:`export_mjcf`; ``loads.gravity`` switches gravity in both engines.
    modes : int
        How many of the lowest natural frequencies to compare (0: none; at most 100).
    json_path : path, optional
        Write the report (schema ``modarm.export_check/1``) there.
    progress : bool or callable, optional
        As :func:`run_study`'s.

    Returns
    -------
    ExportCheck
        ``report`` (the JSON), ``within_tolerance``, ``summary()``, the two engines'
        readouts (``modarm``, ``mujoco``).

    Raises
    ------
    ConfigError
        Bad input, or MuJoCo not installed (``pip install 'modarm[mujoco]'``).
    SolverError
        No stable equilibrium in modarm, or none found in MuJoCo.
    """
    from .export.check import check_export as _check
    from .export.mujoco import require_mujoco
    require_mujoco()
    if json_path is not None:
        checks.output_file(json_path, "json_path")
    if not (isinstance(modes, int) and 0 <= modes <= 100):
        raise ConfigError(f"{modes!r} modes asked: 0 .. 100", field="modes")
    built, dyn, source = _export_arm(arm, materials, dynamics)
    with single_threaded():
        result = _check(built, pressures=pressures, dynamics=dyn, modes=modes,
                        gravity=_loads(loads).gravity, loads=_tip_loads(loads),
                        progress=_progress(progress, "MuJoCo check", "stage"), source=source)
    if json_path is not None:
        checks.write_atomically(json_path, json.dumps(result.as_dict(), indent=1) + "\n",
                                "the check's JSON")
    return result


__all__ += ["export_mjcf", "check_export"]


# ---------------------------------------------------------------- materials from the bench (issue 24)
#: the shipped example tests by name (folder ``materials/``, docs/materials.md): what
#: ``fit_muscle("thin_muscle")`` and the others read when no such file exists
MATERIALS_EXAMPLES = {"thin_muscle": "thin_muscle/tests.yaml", "rubber_thread": "rubber_thread/thread_test.csv",
                      "contraction_module": "contraction_module/torque_test.csv"}


def _example(path):
    """``path``, or the shipped example of that name when no such file exists."""
    p = Path(path)
    if not p.exists() and str(path) in MATERIALS_EXAMPLES:
        from .shipped import shipped
        return shipped("materials", MATERIALS_EXAMPLES[str(path)])
    return p


def _outputs(out, json_path, plots, plot_option: str = "plots") -> None:
    for option, path in (("out", out), ("json_path", json_path)):
        if path is not None:
            checks.output_file(path, option)
    if plots is not None:
        checks.output_dir(plots, plot_option)
        from .lab.plots import require_pyplot
        require_pyplot()


def _assignments(value, option: str) -> dict:
    from .lab.readers import parse_assignments
    return parse_assignments(value, option)


def read_tester_file(path, need=(("force",), ("extension", "length", "strain")), *, columns=None,
                     units=None, separator=None, decimal=None):
    """Read a tensile tester's or torque gauge's export (docs/materials.md, "Tester
    files"): metadata lines, a units row or units in the names, ``,``/``;``/tab,
    decimal commas, N/kN, mm/m/% strain are detected; ``columns``/``units`` (role ->
    column or unit, or ``"force=Load,extension=Travel"``) say the rest.

    Returns
    -------
    TesterData
        ``values`` (role -> array in N, mm, strain fraction, N·mm, rad), ``lines`` (each
        row's line), ``columns``, ``units``, ``sha256``.

    Raises
    ------
    ConfigError
        ``file:line: column: ...`` for anything the file does not hold as expected.
    """
    from .lab.readers import read_tester_file as _read
    return _read(_example(path), need, columns=_assignments(columns, "columns"),
                 units=_assignments(units, "units"), separator=separator, decimal=decimal)


def load_muscle_tests(path, *, columns=None, units=None):
    """A muscle's TESTS.yaml and every tester file it names (``modarm materials
    fit-muscle``'s input; the name of a shipped example, ``thin_muscle``, works too).
    ``columns``/``units`` apply to every test that does not give its own."""
    from .lab.tests_file import load_muscle_tests as _load
    return _load(_example(path), columns=_assignments(columns, "--columns"),
                 units=_assignments(units, "--units"))


def fit_muscle(tests, law: str | None = None, *, base=None, out=None, json_path=None, plots=None,
               columns=None, units=None, table_points: int = 12, progress=None):
    """Fit every registered muscle law to a muscle's tensile tests, score each on the
    pressures it was not fitted on, and choose (``modarm materials fit-muscle``).

    Parameters
    ----------
    tests : path or MuscleTests
        A TESTS.yaml (docs/materials.md), a shipped example's name, or loaded tests.
    law : str, optional
        The law to write (default: the best worst-held-out NRMS).
    base : path, optional
        The materials file whose other sections the output keeps (default: packaged).
    out, json_path, plots : path, optional
        The materials file to write (accepted by every command), the JSON
        (``modarm.muscle_fit/1``), a folder for the figures; every path is tried first.
    columns, units : mapping or str, optional
        For tests that do not say their own.
    table_points : int
        Contractions per pressure of the table law.
    progress : bool or callable, optional

    Returns
    -------
    MuscleFit
        ``chosen`` (law, params, nrms, leave_one_out), ``laws`` (every law's), ``to_json()``;
        ``written`` lists the files written.

    Raises
    ------
    ConfigError
        A bad TESTS.yaml or tester file (file:line), an unknown law, an output path.
    SolverError
        A fit that does not converge.
    """
    from .config.materials import load_muscle_law_plugins
    from .lab.fit_muscle import fit_muscle as _fit
    from .lab.tests_file import MuscleTests
    from .physics.muscles import muscle_law_names
    load_muscle_law_plugins()          # a lab's own laws are fitted and compared too
    if law is not None and law not in muscle_law_names():
        raise ConfigError(f"unknown muscle law {checks.shorten(repr(law))} (known: "
                          f"{', '.join(muscle_law_names())})", field="--law")
    if not (isinstance(table_points, int) and 3 <= table_points <= 200):
        raise ConfigError(f"must be an integer in 3 .. 200, got {table_points!r}", field="--table-points")
    _outputs(out, json_path, plots)
    loaded = tests if isinstance(tests, MuscleTests) else load_muscle_tests(tests, columns=columns, units=units)
    base_materials = _materials(base)
    mu = base_materials.muscle
    r0 = loaded.r0_mm if loaded.r0_mm is not None else getattr(mu, "r0_mm", None)
    with single_threaded():
        result = _fit(loaded, law, r0_mm=r0, passive=mu.passive, table_points=table_points,
                      progress=_progress(progress, "fitting muscle laws", "fit"))
    written = _write_outputs(result, out, json_path, plots, base, "muscle")
    return dataclasses.replace(result, written=tuple(written))


def fit_thread(path, natural_length_mm: float, *, law: str = "polynomial", branch: str = "loading",
               points: int = 40, base=None, out=None, json_path=None, plots=None, columns=None, units=None,
               separator=None, decimal=None):
    """Fit a rubber thread's tensile test to the paper's order-selected polynomial, per
    branch (``modarm materials fit-thread``).

    Parameters
    ----------
    path : path
        The tester file (loading and, where present, unloading), or ``rubber_thread``.
    natural_length_mm : float
        The thread's natural length (the test's start), mm.
    law : {"polynomial", "mooney_rivlin"}
        What the written table carries: the binned test, or the Mooney–Rivlin law at it.
    branch : {"loading", "unloading", "mean", "hysteresis"}
        The written materials' ``thread.branch``.
    points : int
        Bins of normalised length per branch.

    Returns
    -------
    ThreadTestFit
        ``branches`` (order, max_error_n per branch), ``to_json()`` (``modarm.thread_fit/1``);
        ``written``: the files written.

    Raises
    ------
    ConfigError
        A bad file (file:line) or option, no order within the tolerance.
    """
    from .lab.fit_thread import fit_thread as _fit
    if branch not in ("loading", "unloading", "mean", "hysteresis"):
        raise ConfigError(f"expected loading, unloading, mean or hysteresis, got {checks.shorten(repr(branch))}",
                          field="--branch")
    if not (isinstance(points, int) and 5 <= points <= 1000):
        raise ConfigError(f"must be an integer in 5 .. 1000, got {points!r}", field="--points")
    _outputs(out, json_path, plots)
    result = _fit(_example(path), natural_length_mm, law=law, points=points,
                  columns=_assignments(columns, "--columns"), units=_assignments(units, "--units"),
                  separator=separator, decimal=decimal)
    if branch in ("unloading", "mean", "hysteresis") and result.branch("unloading") is None:
        raise ConfigError(f"the test has no unloading branch, so --branch {branch} has nothing to use "
                          f"(use loading)", field="--branch")
    written = _write_outputs(result, out, json_path, plots, base, "thread", branch=branch)
    return dataclasses.replace(result, written=tuple(written))


def fit_module(path, *, module_type: str = "torsion", base=None, out=None, json_path=None, plots=None,
               columns=None, units=None, separator=None, decimal=None, contact_stiffness_n_per_mm: float = 20.0,
               progress=None):
    """Fit a passive module's torsional spring and strut-contact distance, with their
    standard errors, to its torque–twist test (``modarm materials fit-module``).

    Parameters
    ----------
    path : path
        The torque gauge's file (torque and angle), or ``contraction_module``.
    module_type : str
        The module type tested (its default params), unpressurised, with ``base``'s
        materials (threads, idle muscles).
    contact_stiffness_n_per_mm : float
        The contact penalty (an assumption, as ``modarm calibrate``'s measured module).

    Returns
    -------
    ModuleFit
        ``values``/``std_errors`` (``module.torsion_stiffness_nmm_per_rad``,
        ``module.contact_mm``), ``identified``, ``to_json()`` (``modarm.module_fit/1``);
        ``written``: the files written.

    Raises
    ------
    ConfigError
        A bad file (file:line), an unknown module type.
    SolverError
        No stable equilibrium along the test, IPOPT failing, an unverified fit.
    """
    from .lab.fit_module import fit_module as _fit, read_module_test
    if not (math.isfinite(contact_stiffness_n_per_mm) and contact_stiffness_n_per_mm > 0):
        raise ConfigError(f"must be > 0 N/mm, got {contact_stiffness_n_per_mm!r}", field="--contact-stiffness")
    _outputs(out, json_path, plots)
    test = read_module_test(_example(path), columns=_assignments(columns, "--columns"),
                            units=_assignments(units, "--units"), separator=separator, decimal=decimal)
    with single_threaded():
        result = _fit(test, _materials(base), module_type, contact_stiffness=contact_stiffness_n_per_mm,
                      progress=_progress(progress, "fitting the module", "stage"))
    written = _write_outputs(result, out, json_path, plots, base, "module")
    return dataclasses.replace(result, written=tuple(written))


def _write_outputs(result, out, json_path, plots, base, kind: str, **options) -> list[str]:
    from .lab import outputs, plots as figures
    written = []
    if out is not None:
        writer = {"muscle": outputs.write_muscle_materials, "thread": outputs.write_thread_materials,
                  "module": outputs.write_module_materials}[kind]
        written += [str(p) for p in writer(result, out, base, **options)]
    if json_path is not None:
        checks.write_atomically(json_path, json.dumps(result.to_json(), indent=1) + "\n", "the JSON output")
        written.append(str(json_path))
    if plots is not None:
        draw = {"muscle": figures.muscle_figures, "thread": figures.thread_figure,
                "module": figures.module_figure}[kind]
        written += draw(result, plots)
    return written


__all__ += ["read_tester_file", "load_muscle_tests", "fit_muscle", "fit_thread", "fit_module",
            "MATERIALS_EXAMPLES"]
