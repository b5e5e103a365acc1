"""Packaging: a built wheel ships every zoo config where ``python -m sb3_tdmpc_pc2.zoo`` looks for it."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from sb3_tdmpc_pc2.zoo import INSTALLED_CONFIGS

ROOT = Path(__file__).resolve().parents[1]
#: What a build reads: the metadata, the packages and the data files.
SOURCES = ["setup.cfg", "pyproject.toml", "README.md", "sb3_tdmpc_pc2", "envs", "zoo_configs"]


def test_the_wheel_holds_every_zoo_config(tmp_path):
    """About 2-6 s (a pip wheel of a copy of the sources, no dependencies, no build isolation)."""
    source = tmp_path / "src"
    source.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "*.pyc")
    for name in SOURCES:  # a copy: the build writes build/ and *.egg-info beside its sources
        path = ROOT / name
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
    (wheel,) = tmp_path.glob("sb3_tdmpc_pc2-*.whl")
    data = f"{wheel.name.split('-')[0]}-{wheel.name.split('-')[1]}.data/data/{INSTALLED_CONFIGS.as_posix()}/"
    shipped = {name[len(data) :] for name in zipfile.ZipFile(wheel).namelist() if name.startswith(data)}
    configs = {path.relative_to(ROOT / "zoo_configs").as_posix() for path in (ROOT / "zoo_configs").rglob("*.yml")}
    assert {"tdmpcpc2.yml", "cpu_small/tdmpcpc2.yml", "cpu_small/tdmpcpc2_prior025.yml"} <= configs
    assert configs - shipped == set()
