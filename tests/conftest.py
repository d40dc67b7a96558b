"""Shared fixtures: repository paths, the smoke config, the real Nek5000 samples."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

from nek_samples import SAMPLES  # one place decides where the real Nek5000 samples live

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def samples() -> Path:
    """The real Nek5000 output folder; tests that need it skip where it is absent (a user's clone)."""
    if not SAMPLES.is_dir():
        pytest.skip(f"Nek5000 samples not found at {SAMPLES}")
    return SAMPLES


@pytest.fixture(scope="session")
def repo_script():
    """Load a script of the repository that is not a package module (``docs/gen_*.py``) by its path
    relative to the repository root; returns the module."""

    def load(relative: str):
        path = REPO / relative
        spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture
def smoke_cfg(tmp_path):
    """The smoke profile with its data/results/manifest paths redirected into ``tmp_path``."""
    from urbannav_cli.common.config import load_config

    return load_config(REPO / "config" / "smoke.yaml", overrides={"paths": {
        "data": str(tmp_path / "data"), "results": str(tmp_path / "results"),
        "manifest": str(tmp_path / "manifest")}})
