"""Study figures (Figs. 6 and 7) and the missing-matplotlib error."""
from __future__ import annotations

import struct
import sys

import pytest

pytest.importorskip("matplotlib")

from modarm.errors import ConfigError  # noqa: E402
from modarm.plots import FIG6, FIG7, study_figures  # noqa: E402
from modarm.study import StudyConfig, run_study, write_plots  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _materials():
    from modarm.config.materials import default_materials
    return default_materials()


@pytest.fixture(scope="module")
def study():
    return run_study(StudyConfig(_materials()))


def _png_size(path):
    with open(path, "rb") as fh:
        head = fh.read(24)
    assert head[:8] == PNG_MAGIC, f"{path} is not a PNG"
    assert head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def test_figures_written_as_valid_pngs(study, tmp_path):
    out = tmp_path / "figs"  # created by study_figures
    paths = study_figures(study, out)
    assert [p.rsplit("/", 1)[-1] for p in paths] == [FIG6, FIG7]
    for p in paths:
        w, h = _png_size(p)
        assert 800 <= w <= 3000 and 500 <= h <= 2000, (p, w, h)
        size = (out / p.rsplit("/", 1)[-1]).stat().st_size
        assert 20_000 < size < 2_000_000, (p, size)


def test_write_plots_delegates(study, tmp_path):
    paths = write_plots(study, str(tmp_path))
    assert len(paths) == 2 and all(_png_size(p) for p in paths)


def test_study_has_the_classes_the_figures_show(study):
    assert len(study.classes) == 17
    assert study.optimum is not None


def test_missing_matplotlib_is_a_config_error(study, tmp_path, monkeypatch):
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ConfigError, match=r"--plots needs matplotlib: pip install 'modarm\[plots\]'"):
        study_figures(study, tmp_path)
    assert not list(tmp_path.iterdir())  # nothing written
