"""Packaging: a built wheel ships every zoo config where ``python -m sb3_tdmpc_pc2.zoo`` looks for it, and the
published curves where ``--reference results/reference`` finds them."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from sb3_tdmpc_pc2.config_files import INSTALLED_REFERENCE
from sb3_tdmpc_pc2.zoo import INSTALLED_CONFIGS

ROOT = Path(__file__).resolve().parents[1]
#: What a build reads: the metadata, the packages and the data files.
SOURCES = ["setup.cfg", "pyproject.toml", "README.md", "sb3_tdmpc_pc2", "envs", "zoo_configs", "results/reference"]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    """About 2-6 s (a pip wheel of a copy of the sources, no dependencies, no build isolation)."""
    tmp_path = tmp_path_factory.mktemp("wheel")
    source = tmp_path / "src"
    source.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "*.pyc")
    for name in SOURCES:  # a copy: the build writes build/ and *.egg-info beside its sources
        path = ROOT / name
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        if path.is_dir():
            shutil.copytree(path, source / name, ignore=ignore)
        elif path.exists():
            shutil.copy2(path, source / name)
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), "."],
        cwd=source,
        check=True,
        capture_output=True,
    )
    (built,) = tmp_path.glob("sb3_tdmpc_pc2-*.whl")
    return zipfile.ZipFile(built)


def _shipped(wheel: zipfile.ZipFile, installed: Path) -> set[str]:
    """The files the wheel installs under ``<prefix>/installed``, relative to it."""
    name = Path(wheel.filename).name
    data = f"{name.split('-')[0]}-{name.split('-')[1]}.data/data/{installed.as_posix()}/"
    return {entry[len(data) :] for entry in wheel.namelist() if entry.startswith(data)}


def test_the_wheel_holds_every_zoo_config(wheel: zipfile.ZipFile) -> None:
    shipped = _shipped(wheel, INSTALLED_CONFIGS)
    configs = {path.relative_to(ROOT / "zoo_configs").as_posix() for path in (ROOT / "zoo_configs").rglob("*.yml")}
    assert {"tdmpcpc2.yml", "cpu_small/tdmpcpc2.yml", "cpu_small/tdmpcpc2_prior025.yml"} <= configs
    assert configs - shipped == set()


def test_the_wheel_holds_every_published_curve(wheel: zipfile.ZipFile) -> None:
    """``--reference results/reference`` (README, docs/compare.md) from a wheel install: every curve is there."""
    shipped = _shipped(wheel, INSTALLED_REFERENCE)
    reference = ROOT / "results" / "reference"
    curves = {path.relative_to(reference).as_posix() for path in reference.rglob("*.csv")}
    assert {"tdmpc2/cartpole-swingup.csv", "humanoidbench_tdmpc2/h1hand-walk.csv"} <= curves
    assert curves - shipped == set()
