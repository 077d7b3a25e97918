"""Design exploration at scale: ``modarm explore`` (docs/explore.md).

A SPEC names design axes (materials values by their path in the materials file, the
strut length, study settings); every design's study of the 27 arrangements runs as
part of a batch on this process, a local pool of processes or a Dask cluster, and its
rows (one per design × arrangement) are written as they arrive, so an interrupted
sweep resumes where it stopped and ends with the same file.

    spec.py      the SPEC file and its designs
    design.py    how a design reaches the physics (materials, strut length, graphs)
    outcomes.py  a design's rows: branch ends, torsional stiffness, 3D stability, arm
    worker.py    a batch of designs in, rows out (the same on every engine)
    runner.py    the engines (in-process, process pool, Dask), resume, progress
    cluster.py   the Dask engine (optional extra ``cluster``)
    results.py   rows on disk: parts as they arrive, the final Parquet/CSV
    summary.py   the best design per criterion and the Pareto set
    plots.py     the Pareto front and the optimum across the design axes
"""
from __future__ import annotations

from .results import read_rows, write_csv
from .runner import ExploreResult, Interrupted, explore
from .spec import Design, Sweep, load_spec
from .summary import criteria, pareto, summary

__all__ = ["load_spec", "explore", "ExploreResult", "Interrupted", "Sweep", "Design",
           "read_rows", "write_csv", "criteria", "pareto", "summary"]
