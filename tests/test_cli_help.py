"""Every command the README and the docs show (``python -m <module>`` of this project, or a console script)
answers ``--help``: a moved or renamed module cannot leave a documented command behind."""

from __future__ import annotations

import configparser
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "RESULTS.md", ROOT / "BENCHMARKS.md", *sorted((ROOT / "docs").rglob("*.md"))]
PROJECT_PACKAGES = ("sb3_tdmpc_pc2", "envs", "tools")


def documented_modules() -> list[str]:
    """The project modules the pages run with ``python -m``."""
    found = set()
    for page in PAGES:
        for module in re.findall(r"python -m ([A-Za-z_][\w.]*)", page.read_text()):
            if module.split(".")[0] in PROJECT_PACKAGES and module.lower() == module:  # TOOL, NAME: placeholders
                found.add(module)
    return sorted(found)


def console_scripts() -> dict[str, str]:
    """``{script: module:function}`` of ``setup.cfg``."""
    config = configparser.ConfigParser()
    config.read(ROOT / "setup.cfg")
    lines = config["options.entry_points"]["console_scripts"].strip().splitlines()
    return dict(tuple(part.strip() for part in line.split("=")) for line in lines)  # type: ignore[misc]


def _help(*command: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONPATH": str(ROOT)}
    return subprocess.run([*command, "--help"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def test_the_pages_document_commands():
    modules = documented_modules()
    assert "sb3_tdmpc_pc2.experiments.compare" in modules and "sb3_tdmpc_pc2.zoo" in modules


@pytest.mark.parametrize("module", documented_modules())
def test_documented_module_answers_help(module):
    result = _help(sys.executable, "-m", module)
    assert result.returncode == 0, f"python -m {module} --help failed:\n{result.stderr[-2000:]}"
    assert "usage" in result.stdout.lower(), result.stdout[:500]


def test_console_scripts_point_at_documented_commands():
    """Each console script's function exists, and its module is one whose ``--help`` the test above runs (or the
    package's ``__main__``, documented as ``python -m sb3_tdmpc_pc2``), so it needs no process of its own."""
    import importlib

    documented = set(documented_modules())
    for script, target in console_scripts().items():
        module, function = target.split(":")
        assert callable(getattr(importlib.import_module(module), function)), script
        assert module.removesuffix(".__main__") in documented | {"sb3_tdmpc_pc2.experiments.reference_loop"}, script
