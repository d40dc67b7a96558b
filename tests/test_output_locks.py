"""One writer per output for the stages whose whole run was not under the output lock (issue 15,
section 3): simulate wrote into a fixed partial folder, zermelo took the lock only for its final
rename, so a second writer clobbered the first or both "succeeded" and the last one won. Now a
second writer is refused at once with the one-line error, and leaves the output alone."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from urbannav_cli.cli import app
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.common.lock import output_lock

from helpers import smoke_yaml

ROOT = Path(__file__).resolve().parents[1]


def _refused(result, out: Path) -> None:
    assert isinstance(result.exception, UrbannavError), result.output
    assert f"{out.name}: another process" in str(result.exception)
    assert "is writing this output" in str(result.exception)


@pytest.fixture(autouse=True)
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the profile's relative data_manifest/ lands here


def test_second_simulate_into_a_case_is_refused(tmp_path):
    """Before: the second simulate removed the first one's partial folder and wrote its own in it."""
    out = tmp_path / "case"
    with output_lock(out):
        result = CliRunner().invoke(app, ["simulate", "--config", str(ROOT / "config" / "smoke.yaml"),
                                          "--out", str(out)])
    _refused(result, out)
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "data_manifest") == []


def test_second_zermelo_into_a_plans_folder_is_refused_before_planning(tmp_path, monkeypatch):
    """Before: the lock was taken only around the final rename, so a second zermelo planned every pair
    and then replaced the first one's plans (or failed after all that work)."""
    import urbannav_cli.zermelo.cli as zermelo_cli

    cfg = smoke_yaml(tmp_path, evaluate={"n_pairs": 2})
    out = tmp_path / "plans"
    planned = []
    real = zermelo_cli.make_plans
    monkeypatch.setattr(zermelo_cli, "make_plans", lambda *a, **k: planned.append(1) or real(*a, **k))
    with output_lock(out):
        result = CliRunner().invoke(app, ["zermelo", "--config", str(cfg), "--out", str(out)])
    _refused(result, out)
    assert not out.exists() and planned == []  # refused before any plan was made
    result = CliRunner().invoke(app, ["zermelo", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert (out / "plans.npz").is_file() and not (tmp_path / ".plans.lock").exists() and planned == [1]


def test_a_waiting_lock_takes_over_when_the_holder_releases(tmp_path):
    """``output_lock(path, wait=True)`` (the shared flow cache's): a second holder is not refused but
    waits, and gets the lock only after the first released it."""
    import threading

    out = tmp_path / "cache.npy"
    released, acquired = threading.Event(), threading.Event()
    holding = threading.Event()

    def holder():
        with output_lock(out):
            holding.set()
            acquired.wait(0.5)  # the waiter must not get in while this holds
            released.set()

    thread = threading.Thread(target=holder)
    thread.start()
    holding.wait(10)
    with pytest.raises(UrbannavError, match="another process"):  # the default still refuses at once
        with output_lock(out):
            pass
    with output_lock(out, wait=True):
        acquired.set()
        assert released.is_set(), "the waiting lock was granted while the first holder held it"
    thread.join(10)
