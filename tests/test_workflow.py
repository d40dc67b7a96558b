"""The Snakemake workflow: lint-clean, and a dry run plans every stage for each runnable profile."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SNAKEMAKE = shutil.which("snakemake", path=str(Path(sys.executable).parent)) or shutil.which("snakemake")
pytestmark = pytest.mark.skipif(SNAKEMAKE is None, reason="snakemake not installed")


def _run(repo, *args):
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")
    return subprocess.run([SNAKEMAKE, *args], cwd=repo, capture_output=True, text=True, env=env, timeout=300)


def test_lint_is_clean(repo):
    proc = _run(repo, "--lint")
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.parametrize("configfile", [None, "config/smoke.yaml"])
def test_dry_run_plans_all_stages(repo, configfile):
    args = ["-n", "--cores", "2"] + (["--configfile", configfile] if configfile else [])
    proc = _run(repo, *args)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for rule in ("simulate", "convert", "decompose", "index", "train", "zermelo", "evaluate_agent",
                 "evaluate_zermelo", "evaluate_straight", "report"):
        assert f"rule {rule}:" in proc.stdout or f"\n{rule} " in proc.stdout, f"{rule} not planned"
