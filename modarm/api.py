"""modarm as a library: what the command line does, as Python calls.

Everything here is re-exported by ``import modarm`` (see ``modarm.__all__`` and
docs/api.md).  The CLI (:mod:`modarm.cli`) is a thin layer over these functions.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

from .errors import ConfigError
from .physics.blas import single_threaded
from .plan import check_plan


def load_arm(path: str | Path, model: str | None = None):
    """Read an arm YAML file and assemble it in ``model`` (``"c3"`` or ``"3d"``; None:
    C3 unless a module type exists only in 3D or the mounting is not along the axis).

    Returns
    -------
    Arm
        ``arm.solve(pressures={...}, torque_nmm=..., force_n=...)`` gives an ArmState.

    Raises
    ------
    ConfigError
        ``file:line: field: message`` for anything wrong in the file.
    """
    from .config.arm import load_arm as _load
    return _load(str(path)).build(model)


def load_sequence(path: str | Path, arm: str | Path | None = None):
    """Read a sequence YAML file, its arm (``arm`` overrides the file's ``arm:``) and
    its task, flattened to a checked plan (a :class:`~modarm.config.sequence.LoadedSequence`)."""
    from .config.sequence import load_sequence as _load
    return _load(str(path), None if arm is None else str(arm))


def make_sim_backend(seq, arm=None, tick_hz: float = 100.0, geometry: bool = True,
                     model: str | None = None):
    """The simulated arm of a loaded sequence, with its task (a fresh task state), in
    ``model`` (``"c3"``, ``"3d"``; None: as :func:`load_arm` chooses)."""
    from .run.sim import SimBackend
    arm = arm if arm is not None else seq.arm.build(model)
    task = None
    if seq.task is not None:
        task = type(seq.task)(seq.task.params)   # every run starts from the task's rest
    return SimBackend(arm, seq.arm.group_valve, task, tick_hz=tick_hz, geometry=geometry)


def make_serial_backend(seq, port: str | None = None, protocol: str | None = None,
                        baud: int | None = None):
    """Real valves over a serial port for a loaded sequence (``port``, ``protocol`` and
    ``baud`` override the arm file's ``hardware:`` section)."""
    from .hw.serial_backend import SerialBackend
    hw = seq.arm.spec.hardware
    url = port or (hw.port if hw else None)
    if url is None:
        raise ConfigError("no serial port: give --port or hardware.port in the arm file",
                          field="--port")
    return SerialBackend(url, baud or (hw.baud if hw and not protocol else None),
                         protocol or (hw.protocol if hw else "firmata"))


def check_tick(seq, tick_hz: float, backend=None) -> None:
    """Ticks must be finer than the shortest step, or steps would fall between them, and
    (with ``backend``) as fine as the backend's link needs (a heartbeat)."""
    import math
    if not (math.isfinite(tick_hz) and tick_hz > 0):
        raise ConfigError(f"must be a positive number of Hz, got {tick_hz}", field="--tick-hz")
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


def run_sequence(seq, *, backend: str = "sim", mode: str | None = None, rrd: str | None = None,
        spawn: bool = False, connect: str | None = None, json_path: str | None = None,
        port: str | None = None, protocol: str | None = None, baud: int | None = None,
        tick_hz: float = 100.0, arm=None, sinks=(), model: str | None = None):
    """Run a loaded sequence; return its :class:`~modarm.run.runlog.RunLog`.

    Parameters
    ----------
    seq : LoadedSequence
        From :func:`load_sequence`.
    backend : {"sim", "serial"}
    mode : {"fast", "realtime"}, optional
        Default fast in simulation, real time on hardware (which refuses fast).
    rrd, spawn, connect
        A rerun recording file, a viewer to start, a viewer to stream to.
    json_path : str, optional
        Where the run log is written (also on abort).
    sinks : sequence
        More observers (:class:`~modarm.run.backend.RunSink`).
    model : {"c3", "3d"}, optional
        The simulated arm's model (default: as :func:`load_arm` chooses).

    Raises
    ------
    AbortedRun
        The run stopped early (after venting every valve; the log is complete up to
        the abort).
    ConfigError
        Bad input, found before anything is energised.
    """
    from .run.runlog import RunLog
    from .run.sequencer import Sequencer
    mode = mode or ("fast" if backend == "sim" else "realtime")
    if backend == "serial" and mode == "fast":
        raise ConfigError("real valves run in real time only", field="--fast")
    check_plan(seq.plan, seq.valves)
    check_tick(seq, tick_hz)
    # Build the backend first: a bad port or arm fails before any file is opened, and
    # compiling the arm's energies (first run on a machine) is not counted as run time.
    if backend == "sim":
        be = make_sim_backend(seq, arm=arm, tick_hz=tick_hz, model=model)
    elif backend == "serial":
        be = make_serial_backend(seq, port, protocol, baud)
        be.check_config(seq.valves, seq.arm.spec.supply_mpa)   # before any file is opened
    else:
        raise ConfigError(f"unknown backend {backend!r} (known: sim, serial)", field="--backend")
    check_tick(seq, tick_hz, be)
    all_sinks: list = list(sinks)
    if rrd or spawn or connect:
        from .run.rerun_sink import RerunSink
        all_sinks.append(RerunSink(rrd, spawn=spawn, connect_url=connect,
                                   recording_name=Path(seq.path).stem,
                                   pmax_mpa=seq.arm.spec.supply_mpa or 0.4))
    log = RunLog(json_path, mode)   # its wall clock starts here: set-up is not run time
    if seq.task is not None:
        log.describe_task(seq.task.log_key, seq.task.progress_keys)
    all_sinks.insert(0, log)
    try:
        with single_threaded():
            Sequencer(seq.plan, be, all_sinks, mode, valves=seq.valves,
                      supply_mpa=seq.arm.spec.supply_mpa, tick_hz=tick_hz).run()
    finally:
        log.close()  # also on abort; the sequencer has closed it already (idempotent)
        task = getattr(be, "task", None)
        log.outcome = task.outcome() if task is not None else ""
    return log


def run_study(materials=None, *, strut_length_mm: float = 130.0, contact_mm: float = 9.0,
          pmax_mpa: float = 0.4, dp_mpa: float = 0.05, progress=None, check_3d: bool = True):
    """The paper's study of the 27 arrangements (:func:`modarm.study.run_study`).

    ``materials`` is a path to a materials YAML file, a Materials, or None (the packaged
    defaults); ``check_3d``: check every state for stability in 3D (``modarm study``
    without ``--no-stability``)."""
    from .config.materials import default_materials, load_materials
    from .physics.materials import Materials
    from .study import StudyConfig, run_study
    if materials is None:
        mats = default_materials()
    elif isinstance(materials, Materials):
        mats = materials
    else:
        mats = load_materials(materials)
    with single_threaded():
        return run_study(StudyConfig(mats, strut_length_mm, contact_mm, pmax_mpa, dp_mpa),
                         progress=progress, check_3d=check_3d)


def predict(arm, pressures: Mapping[str, float] | None = None, *, torque_nmm: float = 0.0,
            force_n: float = 0.0, gravity: bool = True):
    """The resting pose and the loaded state of ``arm`` (the two states ``modarm arm``
    reports): ``(rest, loaded)`` ArmStates."""
    from .arm.statics import predict as _predict
    return _predict(arm, pressures, torque_nmm, force_n, gravity)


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
    from .explore.spec import find_spec, load_spec
    return load_spec(find_spec(str(path)))


def explore(spec, *, out: str | Path | None = None, workers: int | None = None, scheduler=None,
            resume: bool = False, limit: int | None = None, batch: int | None = None,
            csv: str | Path | None = None, json_path: str | Path | None = None,
            plots: str | Path | None = None, progress: bool | None = None,
            scheduler_timeout: float = 10.0):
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

    Returns
    -------
    ExploreResult
        ``rows`` (one dict per design × arrangement), ``out``, counts and timing;
        :func:`modarm.explore.summary` of it is the JSON summary.

    Raises
    ------
    ConfigError
        A bad SPEC or option.
    Interrupted
        Ctrl-C or a failed worker: the rows done are kept; ``resume=True`` continues.
    """
    import json

    from .explore import explore as _explore
    from .explore.summary import summary
    from .explore.spec import Sweep
    sweep = spec if isinstance(spec, Sweep) else load_design_spec(spec)
    for option, path in (("--json", json_path),):
        if path is not None and not Path(path).parent.is_dir():
            raise ConfigError(f"folder '{Path(path).parent}' does not exist (for {path})", field=option)
    with single_threaded():
        res = _explore(sweep, out if out is not None else f"{sweep.name}.parquet", workers=workers,
                       scheduler=scheduler, resume=resume, limit=limit, batch=batch, csv=csv,
                       progress=progress, scheduler_timeout=scheduler_timeout)
    if json_path is not None:
        with open(json_path, "w") as fh:
            json.dump(summary(res), fh, indent=1)
            fh.write("\n")
    if plots is not None:
        from .explore.plots import explore_figures
        explore_figures(res.sweep, res.rows, plots)
    return res


__all__ = ["load_arm", "load_sequence", "run_sequence", "run_study", "predict", "make_sim_backend",
           "make_serial_backend", "check_tick", "load_design_spec", "explore"]


# ---------------------------------------------------------------- experiments (issue 10)
def load_recording(path: str | Path, fmt: str | None = None, mapping: str | Path | None = None):
    """A motion-capture recording (generic CSV, Motive CSV or C3D; ``fmt`` csv | motive |
    c3d, default from the file) as a :class:`modarm.experiments.recording.Recording`,
    markers mapped to vertices by ``mapping`` (a YAML file) where the format needs it."""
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
                       materials=_materials(materials), progress=progress)


def calibrate(data, arrangement, fit, *, materials=None, strut_length_mm: float = 130.0,
              progress=None):
    """Fit design parameters (``fit``: names such as ``thread.scale``, ``muscle.a``) to
    measured points (``data``: paths of ``modarm mocap`` JSON or CSV
    ``pressure_mpa, psi_deg, height_ratio[, branch]`` files, or loaded data sets) with
    one CasADi NLP (``modarm calibrate``): a :class:`modarm.experiments.calibrate.Fit`."""
    from .experiments.calibrate import calibrate as run, load_dataset
    from .experiments.module import arrangement_arg
    arr = arrangement_arg(arrangement) if isinstance(arrangement, str) else arrangement
    sets = [load_dataset(d, arr) if isinstance(d, (str, Path)) else d for d in data]
    with single_threaded():
        return run(sets, list(fit), _materials(materials), strut_length_mm=strut_length_mm,
                   progress=progress)


def _materials(materials):
    from .config.materials import default_materials, load_materials
    from .physics.materials import Materials
    if materials is None:
        return default_materials()
    return materials if isinstance(materials, Materials) else load_materials(materials)


__all__ += ["load_recording", "analyse_recording", "calibrate"]
