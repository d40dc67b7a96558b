"""Config profiles, manifest records and `urbannav data verify / lineage / status`."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from urbannav_cli.cli import app
from urbannav_cli.common.atomic import atomic_dir, atomic_file
from urbannav_cli.common.config import load_config
from urbannav_cli.common.errors import UrbannavError
from urbannav_cli.common.manifest import write_record

runner = CliRunner()


@pytest.mark.parametrize("profile", ["smoke", "config", "paper"])
def test_profiles_validate(repo, profile):
    cfg = load_config(repo / "config" / f"{profile}.yaml")
    assert cfg["domain"]["x"] == [-2.0, 5.0]
    assert cfg["snapshots"]["train"][1] <= cfg["snapshots"]["test"][0], "train and test splits overlap"


def test_bad_config_is_one_line_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("profile: x\ngrid:\n  shape: [10, 10]\n")
    with pytest.raises(UrbannavError, match=r"bad.yaml: grid.shape"):
        load_config(bad)
    with pytest.raises(UrbannavError, match="not found"):
        load_config(tmp_path / "missing.yaml")


def test_atomic_outputs_leave_nothing_on_failure(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_file(tmp_path / "out.txt") as tmp:
            tmp.write_text("partial")
            raise RuntimeError("boom")
    with pytest.raises(RuntimeError):
        with atomic_dir(tmp_path / "outdir") as tmp:
            (tmp / "a").write_text("partial")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def _two_stage_records(tmp_path):
    cfg = {"profile": "t", "paths": {"manifest": str(tmp_path / "manifest")}}
    raw = tmp_path / "raw.bin"
    raw.write_bytes(b"raw case")
    mid = tmp_path / "mid"
    mid.mkdir()
    (mid / "a.h5").write_bytes(b"grid data")
    out = tmp_path / "out.bin"
    out.write_bytes(b"blocks")
    write_record(cfg, "convert", {"shape": [4, 4, 4]}, inputs=[raw], outputs=[mid])
    write_record(cfg, "decompose", {"size": 10}, inputs=[mid], outputs=[out])
    return cfg, raw, mid, out


def test_record_fields_and_lineage(tmp_path):
    cfg, raw, mid, out = _two_stage_records(tmp_path)
    rec = json.loads((tmp_path / "manifest" / "t" / "decompose.json").read_text())
    for key in ("stage", "params", "package_version", "git_commit", "inputs", "outputs", "input_records", "versions"):
        assert key in rec
    assert rec["input_records"][0]["stage"] == "convert"
    assert set(rec["versions"]) >= {"python", "numpy", "numba", "torch", "h5py"}
    result = runner.invoke(app, ["data", "lineage", str(out), "--manifest", str(tmp_path / "manifest")])
    assert result.exit_code == 0, result.output
    assert result.output.index("decompose") < result.output.index("convert")


def test_verify_names_changed_and_removed_files(tmp_path):
    cfg, raw, mid, out = _two_stage_records(tmp_path)
    manifest = str(tmp_path / "manifest")
    ok = runner.invoke(app, ["data", "verify", "--manifest", manifest])
    assert ok.exit_code == 0, ok.output
    (mid / "a.h5").write_bytes(b"tampered!")
    out.unlink()
    bad = runner.invoke(app, ["data", "verify", "--manifest", manifest])
    assert bad.exit_code == 1
    assert "a.h5" in bad.output and "changed" in bad.output
    assert "out.bin" in bad.output and "missing" in bad.output


def test_status_marks_downstream_stale(tmp_path):
    cfg, raw, mid, out = _two_stage_records(tmp_path)
    manifest = str(tmp_path / "manifest")
    assert runner.invoke(app, ["data", "status", "--manifest", manifest]).exit_code == 0
    raw.write_bytes(b"a different raw case")
    res = runner.invoke(app, ["data", "status", "--manifest", manifest])
    assert res.exit_code == 1
    assert "t/convert: stale: inputs changed" in res.output
    assert "t/decompose: stale: upstream convert is stale" in res.output


def test_console_script_reports_user_errors_in_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "urbannav_cli.cli", "data", "verify", "--manifest",
                           str(tmp_path / "nope")], capture_output=True, text=True)
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0 and "nope" in proc.stderr and "Traceback" not in proc.stderr
