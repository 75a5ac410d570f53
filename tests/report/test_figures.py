"""The matplotlib figures: files written, PNG and PDF (a valid PDF), not blank, and the qualitative strip showing the three subtask-state colours."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

sys.path.insert(0, str(Path(__file__).parent))

import run_fixture

from agrivln.data import dataset_stats, load_dataset
from agrivln.report import (
    qualitative_figure,
    write_dataset_figures,
    write_run_figures,
)


def assert_not_blank(path: Path) -> None:
    assert path.stat().st_size > 2000
    with Image.open(path) as img:
        pixels = np.asarray(img.convert("L"), dtype=float)
    assert pixels.std() > 10, f"{path} looks blank"


def assert_pdf(path: Path) -> None:
    data = path.read_bytes()
    assert data.startswith(b"%PDF") and len(data) > 1000


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    return run_fixture.write_run(tmp_path_factory.mktemp("figures"))


def test_run_figures_are_written_and_not_blank(run: Path, tmp_path: Path) -> None:
    written = write_run_figures(run, tmp_path / "figs")
    names = sorted(p.name for p in written)
    assert names == [
        "qualitative_farm_1.pdf",
        "qualitative_farm_1.png",
        "scene_sr_ne.pdf",
        "scene_sr_ne.png",
    ]
    for path in written:
        (assert_not_blank if path.suffix == ".png" else assert_pdf)(path)


def test_qualitative_strip_shows_frames_and_state_colours(run: Path, tmp_path: Path) -> None:
    png, pdf = qualitative_figure(run, tmp_path / "q", episode="garden_5", n_frames=6)
    assert_pdf(pdf)
    with Image.open(png) as img:
        rgb = np.asarray(img.convert("RGB")).reshape(-1, 3).astype(int)
    # The three subtask-state colours of the paper's figure appear (grey, blue, green).
    for colour in ((0xB5, 0xB5, 0xB5), (0x1E, 0x6F, 0xD9), (0x2E, 0x9E, 0x4F)):
        assert (np.abs(rgb - colour).sum(axis=1) < 12).sum() > 50, colour
    # The drawn sky of the frames is there too (frame 0.6 s is missing: a grey placeholder).
    assert (np.abs(rgb - (160, 200, 240)).sum(axis=1) < 12).sum() > 1000


def test_qualitative_strip_refuses_an_episode_without_steps(run: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no episode"):
        qualitative_figure(run, tmp_path / "q", episode="nothing_1")


def test_two_runs_share_the_scene_figure(run: Path, tmp_path: Path) -> None:
    other = run_fixture.write_run(
        tmp_path, name="b", dataset=Path(run).parent / "a2a", method="random"
    )
    written = write_run_figures([run, other], tmp_path / "figs", episode="forest_3", n_frames=4)
    assert {p.name for p in written} >= {
        "scene_sr_ne.png",
        "qualitative_1_forest_3.png",
        "qualitative_2_forest_3.png",
    }


@pytest.mark.parametrize("kind", ["folder", "dataset", "stats"])
def test_dataset_figures_from_folder_dataset_or_stats(run: Path, tmp_path: Path, kind: str) -> None:
    folder = Path(run).parent / "a2a"
    source = {
        "folder": lambda: folder,
        "dataset": lambda: load_dataset(folder),
        "stats": lambda: dataset_stats(load_dataset(folder)),
    }[kind]()
    png, pdf = write_dataset_figures(source, tmp_path)
    assert png.name == "dataset_distributions.png"
    assert_not_blank(png)
    assert_pdf(pdf)


def test_report_and_data_stats_write_figures(run: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from agrivln.cli import app

    result = CliRunner().invoke(app, ["report", str(run), "--figures", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "r" / "scene_sr_ne.png").is_file()
    assert (tmp_path / "r" / "qualitative_farm_1.pdf").is_file()
    dataset = Path(run).parent / "a2a"
    result = CliRunner().invoke(
        app, ["data", "stats", str(dataset), "--figures", str(tmp_path / "d")]
    )
    assert result.exit_code == 0, result.output
    assert_not_blank(tmp_path / "d" / "dataset_distributions.png")
