"""Config profiles, manifest records and `urbannav data verify / lineage / status`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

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
    assert set(rec["cpu"]) == {"machine", "model", "math_paths"} and set(rec["cpu"]["math_paths"]) >= {"MKL_CBWR"}
    result = runner.invoke(app, ["data", "lineage", str(out), "--manifest", str(tmp_path / "manifest")])
    assert result.exit_code == 0, result.output
    assert result.output.index("decompose") < result.output.index("convert")


def test_a_run_writing_elsewhere_gets_a_record_of_its_own_and_overwrites_nothing(tmp_path):
    cfg, raw, mid, out = _two_stage_records(tmp_path)
    profile_dir = tmp_path / "manifest" / "t"
    pipeline_record = (profile_dir / "decompose.json").read_text()
    by_hand = tmp_path / "elsewhere" / "out.bin"
    by_hand.parent.mkdir()
    by_hand.write_bytes(b"other blocks")
    path = write_record(cfg, "decompose", {"size": 20}, inputs=[mid], outputs=[by_hand])
    assert path.parent == profile_dir and path.name.startswith("decompose@") and path.suffix == ".json"
    assert (profile_dir / "decompose.json").read_text() == pipeline_record  # the pipeline's lineage stands
    assert json.loads(path.read_text())["input_records"][0]["stage"] == "convert"
    assert write_record(cfg, "decompose", {"size": 21}, inputs=[mid], outputs=[by_hand]) == path  # its own again
    assert write_record(cfg, "decompose", {"size": 10}, inputs=[mid], outputs=[out]) == profile_dir / "decompose.json"
    assert sorted(p.name for p in profile_dir.glob("decompose*.json")) == ["decompose.json", path.name]
    for target, where in ((out, "1 files in .\n"), (by_hand, "1 files in elsewhere\n")):  # each to its own record
        result = runner.invoke(app, ["data", "lineage", str(target), "--manifest", str(tmp_path / "manifest")])
        assert result.exit_code == 0 and result.output.startswith("decompose") and where in result.output, result.output
        assert "<- convert" in result.output


def test_dataset_profile_is_the_profile_that_recorded_the_dataset(tmp_path):
    """The data stages of a dataset keep their records under one profile: the run's own when it has
    such records or nobody has, else the one other profile that has; ambiguity keeps the run's."""
    from urbannav_cli.common.manifest import dataset_profile

    mroot = tmp_path / "data_manifest"

    def record(profile, stage, path):
        (mroot / profile).mkdir(parents=True, exist_ok=True)
        (mroot / profile / f"{stage}.json").write_text(json.dumps({"outputs": [{"path": path}]}))

    data = tmp_path / "data" / "default"
    assert dataset_profile(mroot, data, "study") == "study"
    record("default", "simulate", "data/default/case/urban.nek5000")
    record("study", "train-lstm-s0", "data/default/index/index.json")  # not a data stage
    record("other", "index", "data/default-seed1/index/index.json")  # another dataset (a name prefix)
    assert dataset_profile(mroot, data, "study") == "default"
    assert dataset_profile(mroot, data, "default") == "default"
    assert dataset_profile(mroot, tmp_path / "data" / "default-seed1", "study") == "other"
    record("study", "convert", "data/default/grid/grid.h5")
    assert dataset_profile(mroot, data, "study") == "study"  # its own record wins
    record("third", "decompose", "data/default/blocks/b.h5")
    assert dataset_profile(mroot, data, "fourth") == "fourth"  # several owners: ambiguous
    (mroot / "default" / "index.json").write_text("{not json")
    assert dataset_profile(mroot, data, "study") == "study"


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


def _mtime(path: Path) -> float:
    return path.stat().st_mtime


def test_settle_stamps_up_to_date_stages_in_lineage_order_and_leaves_stale_ones(tmp_path):
    cfg, raw, mid, out = _two_stage_records(tmp_path)
    manifest = str(tmp_path / "manifest")
    for age, path in ((0, raw), (100, mid / "a.h5"), (100, mid), (200, out)):  # as a fresh clone may leave them
        os.utime(path, (1.7e9 - age, 1.7e9 - age))
    res = runner.invoke(app, ["data", "settle", "--manifest", manifest])
    assert res.exit_code == 0, res.output
    assert _mtime(raw) < _mtime(mid / "a.h5") < _mtime(out)
    assert _mtime(mid) == _mtime(mid / "a.h5")  # the folder convert filled, as Snakemake's directory() reads it
    stamped = _mtime(out)
    raw.write_bytes(b"another raw case")  # now both stages are stale: settle must leave them old
    os.utime(raw, (1.8e9, 1.8e9))
    res = runner.invoke(app, ["data", "settle", "--manifest", manifest])
    assert res.exit_code == 0, res.output
    assert "t/convert: stale" in res.output and "t/decompose: stale" in res.output
    assert _mtime(out) == stamped < _mtime(raw)


def test_settle_keeps_the_hashes_of_files_it_only_re_dates(tmp_path, monkeypatch):
    """A file whose sha256 was known before a settle is still known after it (only its times changed),
    so the next reader does not hash it again (100 s of block files on the paper-local profile); one
    that was not known stays unknown, and a file written afterwards is unknown again."""
    from urbannav_cli.common.manifest import VerifiedFiles, sha256_file

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    cfg, raw, mid, out = _two_stage_records(tmp_path)
    block = mid / "a.h5"
    assert VerifiedFiles(mid).known(block) == sha256_file(block)  # its stage remembered what it recorded
    os.utime(out, (1.6e9, 1.6e9))  # re-dated outside settle: no longer known
    assert VerifiedFiles(out.parent).known(out) is None
    before = _mtime(block)
    res = runner.invoke(app, ["data", "settle", "--manifest", str(tmp_path / "manifest")])
    assert res.exit_code == 0, res.output
    assert _mtime(block) != before  # re-dated by settle, and still known
    assert VerifiedFiles(mid).known(block) == sha256_file(block)
    assert VerifiedFiles(out.parent).known(out) is None
    block.write_bytes(b"rewritten")
    assert VerifiedFiles(mid).known(block) is None


def test_settle_makes_snakemake_agree_with_the_recorded_hashes(tmp_path):
    pytest.importorskip("snakemake")
    cfg, raw, mid, out = _two_stage_records(tmp_path)
    (tmp_path / "Snakefile").write_text(
        'rule decompose:\n    input: "mid"\n    output: "out.bin"\n    benchmark: "logs/t/bench/decompose.tsv"\n'
        '    shell: "echo rerun > {output}"\n'
        'rule convert:\n    input: "raw.bin"\n    output: directory("mid")\n'
        '    shell: "mkdir -p {output} && echo rerun > {output}/a.h5"\n')
    (mid / ".snakemake_timestamp").touch()
    os.utime(raw, (1.8e9, 1.8e9))  # dated in the future, it looks newer than everything made from it
    bench = tmp_path / "logs" / "t" / "bench" / "decompose.tsv"  # left by an earlier run: Snakemake counts it an output
    bench.parent.mkdir(parents=True)
    bench.write_text("s\n1.0\n")
    os.utime(bench, (1.6e9, 1.6e9))

    def planned() -> str:
        proc = subprocess.run([sys.executable, "-m", "snakemake", "-n", "--cores", "1", "out.bin"], cwd=tmp_path,
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout + proc.stderr

    assert "rule convert" in planned()
    assert runner.invoke(app, ["data", "settle", "--manifest", str(tmp_path / "manifest")]).exit_code == 0
    assert "Nothing to be done" in planned()
    assert (mid / "a.h5").read_bytes() == b"grid data"
    assert bench.read_text() == "s\n1.0\n" and _mtime(bench) > _mtime(out)


def test_console_script_reports_user_errors_in_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "urbannav_cli.cli", "data", "verify", "--manifest",
                           str(tmp_path / "nope")], capture_output=True, text=True)
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0 and "nope" in proc.stderr and "Traceback" not in proc.stderr


# -- strict configuration ---------------------------------------------------------------------

def _leaves(node: dict, prefix=()):
    for key, value in node.items():
        if isinstance(value, dict) and value:
            yield from _leaves(value, prefix + (key,))
        else:
            yield prefix + (key,), value


def _mappings(node: dict, prefix=()):
    yield prefix
    for key, value in node.items():
        if isinstance(value, dict):
            yield from _mappings(value, prefix + (key,))


def _nest(path, value):
    out = value
    for key in reversed(path):
        out = {key: out}
    return out


def _profile(tmp_path, text: str):
    path = tmp_path / "profile.yaml"
    path.write_text(text)
    return path


def test_typo_in_a_key_is_rejected_naming_the_key_and_the_file(tmp_path):
    path = _profile(tmp_path, "profile: t\nagents:\n  ppo:\n    total_timestep: 5\n")
    with pytest.raises(UrbannavError, match=r"^.*profile\.yaml: agents\.ppo\.total_timestep: unknown key"):
        load_config(path)
    result = runner.invoke(app, ["train", "--config", str(path), "--variant", "lstm",
                                 "--out", str(tmp_path / "run")])
    assert result.exit_code == 1 and not (tmp_path / "run").exists()
    assert "agents.ppo.total_timestep" in str(result.exception)


# mappings whose keys are names the user chooses (variants, zero-shot conditions): any well-formed name is a key
NAME_MAPS = {("agents", "variants"), ("evaluate", "conditions")}


def test_unknown_keys_are_rejected_at_every_level():
    from urbannav_cli.common.config import defaults

    levels = [p for p in _mappings(defaults()) if p not in NAME_MAPS]
    assert len(levels) > 15
    for path in levels:
        bogus = path + ("bogus_key",)
        if path == ("agents", "variants"):  # the registry's keys are names: a new one is a new (here invalid) variant
            with pytest.raises(UrbannavError, match=r"defaults: agents\.variants: 'bogus_key' does not match"):
                load_config(overrides=_nest(bogus, 1))
            continue
        with pytest.raises(UrbannavError, match=r"defaults: " + r"\.".join(bogus) + ": unknown key"):
            load_config(overrides=_nest(bogus, 1))


def test_every_default_leaf_is_typed_by_the_schema():
    """A value of the wrong type at any leaf of defaults.yaml is rejected, naming that leaf
    (before the strict schema, 24 leaves such as agents.gtrxl.attention_num_heads were unchecked)."""
    from urbannav_cli.common.config import defaults

    leaves = list(_leaves(defaults()))
    assert len(leaves) > 120
    for path, _ in leaves:
        with pytest.raises(UrbannavError, match=r"\.".join(path) + ": "):
            load_config(overrides=_nest(path, {"not": "a valid value"}))


def test_every_schema_key_has_a_default():
    """One source of truth: each key the schema knows is set in defaults.yaml (paths.case is the
    one optional key: setting it means "use my Nek5000 case")."""
    from urbannav_cli.common.config import _schema, defaults

    def walk(schema, node, prefix):
        for key, sub in schema.get("properties", {}).items():
            path = prefix + (key,)
            if path == ("paths", "case"):
                continue
            assert key in node, f"{'.'.join(path)}: in the schema but not in defaults.yaml"
            if sub.get("type") == "object" and "properties" in sub:
                walk(sub, node[key], path)

    walk(_schema(), defaults(), ())


def test_duplicate_keys_are_an_error(tmp_path):
    path = _profile(tmp_path, "profile: t\nagents:\n  ppo:\n    num_envs: 8\n    num_envs: 16\n")
    with pytest.raises(UrbannavError, match=r"profile\.yaml: not valid YAML \(duplicate key 'num_envs' at line 5"):
        load_config(path)
    path = _profile(tmp_path, "profile: t\nprofile: u\n")
    with pytest.raises(UrbannavError, match="duplicate key 'profile'"):
        load_config(path)


def test_config_path_that_is_a_directory_is_a_one_line_error(tmp_path):
    with pytest.raises(UrbannavError, match="is a directory"):
        load_config(tmp_path)


@pytest.mark.parametrize("override, message", [
    ({"snapshots": {"train": [0, 9], "test": [8, 12]}}, r"snapshots\.test: \[8, 12\) overlaps snapshots\.train"),
    ({"snapshots": {"train": [4, 12], "test": [0, 6]}}, r"snapshots\.test: \[0, 6\) overlaps"),
    ({"snapshots": {"test": [8, 13]}}, r"snapshots\.test: \[8, 13\) runs past snapshots\.count = 12"),
    ({"snapshots": {"train": [5, 5]}}, r"snapshots\.train: \[5, 5\) is empty"),
    ({"agents": {"ppo": {"num_envs": 8, "num_minibatches": 3}}}, r"agents\.ppo\.num_envs: 8 is not divisible"),
    ({"agents": {"gtrxl": {"attention_num_heads": 3}}}, r"agents\.gtrxl\.attention_num_heads: 3 does not divide"),
])
def test_cross_field_rules(repo, override, message):
    with pytest.raises(UrbannavError, match=r"smoke\.yaml: " + message):
        load_config(repo / "config" / "smoke.yaml", overrides=override)


def test_snapshot_count_must_match_the_data(tmp_path, smoke_cfg):
    from flow_fixtures import quadratic_field, write_grid

    from urbannav_cli.blocks.decompose import decompose
    from urbannav_cli.blocks.index import build_index

    write_grid(tmp_path / "grid", (12, 7, 5), 14, quadratic_field)  # 14 snapshots, config says 12
    decompose(tmp_path / "grid", tmp_path / "blocks", 3)
    with pytest.raises(UrbannavError, match=r"blocks: holds 14 snapshots but the config's snapshots\.count is 12"):
        build_index(smoke_cfg, tmp_path / "blocks", tmp_path / "index")
    assert not (tmp_path / "index").exists()


@pytest.mark.slow
def test_schema_ships_in_the_wheel_and_validates_there(tmp_path, repo):
    """Built as a wheel and imported from outside the source tree, a typo is still rejected
    (the schema once lived in workflow/, outside the package, and a wheel validated nothing)."""
    import zipfile

    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(wheels), str(repo)], check=True, capture_output=True, timeout=300)
    wheel = next(wheels.glob("urbannav-*.whl"))
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    assert (site / "urbannav_cli" / "common" / "config.schema.yaml").is_file()
    code = ("import urbannav_cli.common.config as c, sys; assert c.__file__.startswith(sys.argv[1]), c.__file__\n"
            "c.load_config(overrides={'agents': {'ppo': {'total_timestep': 5}}})")
    proc = subprocess.run([sys.executable, "-c", code, str(site)], cwd=tmp_path, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(site)})
    assert proc.returncode == 1
    assert "agents.ppo.total_timestep: unknown key" in proc.stderr


def test_no_literal_code_defaults_for_config_keys():
    """``section.get("key", <literal>)`` for a key of defaults.yaml is a second source of truth.
    The one kept fallback (old checkpoints) says so on its line or the line above."""
    import ast

    import urbannav_cli
    from urbannav_cli.common.config import defaults

    keys = {path[-1] for path, _ in _leaves(defaults())}
    root = Path(urbannav_cli.__file__).parent
    offenders = []
    for path in root.rglob("*.py"):
        lines = path.read_text().splitlines()
        for node in ast.walk(ast.parse("\n".join(lines))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get"
                    and len(node.args) == 2 and isinstance(node.args[0], ast.Constant)
                    and node.args[0].value in keys and isinstance(node.args[1], ast.Constant)
                    and node.args[1].value is not None):
                context = " ".join(lines[max(0, node.lineno - 3):node.lineno])
                if "fallback" not in context.lower():
                    offenders.append(f"{path.relative_to(root)}:{node.lineno}")
    assert not offenders, offenders


def test_a_neutral_new_key_leaves_the_rerun_hash_as_it_was_before_the_key_existed():
    from urbannav_cli.common.config import NEUTRAL_NEW_KEYS, defaults, section_hash, without_neutral_new_keys

    for path, neutral in NEUTRAL_NEW_KEYS.items():
        cfg = defaults()
        node = cfg
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = neutral  # a profile that pins the key at its neutral value
        before = json.loads(json.dumps(cfg))
        parent = before
        for key in path[:-1]:
            parent = parent[key]
        del parent[path[-1]]  # the config as it was before the key was added
        section = path[0]

        def rerun_hash(c, section=section):
            return section_hash({section: without_neutral_new_keys(c[section], (section,))}, section)

        assert rerun_hash(cfg) == section_hash({section: before[section]}, section)
        node[path[-1]] = 0.5 if neutral != 0.5 else 0.25
        assert rerun_hash(cfg) != section_hash({section: before[section]}, section)
    assert defaults()["agents"]["ppo"]["thrust_init"] != NEUTRAL_NEW_KEYS[("agents", "ppo", "thrust_init")]


def test_packaged_defaults_match_the_code_behaviour():
    """Examples the issue named: the code uses the defaults.yaml values."""
    from urbannav_cli.agents.networks import make_agent
    from urbannav_cli.env.params import env_spec
    from urbannav_cli.zermelo.planner import ZermeloProblem

    cfg = load_config()
    agent = make_agent("lstm", 53, 3, cfg)
    assert float(agent.heads.log_std.detach()[0]) == cfg["agents"]["ppo"]["log_std_init"] == 0.0
    assert env_spec(cfg).start_pitch_max == cfg["env"]["start_pitch_max"]
    assert ZermeloProblem.from_config(cfg).warm_iterations == cfg["zermelo"]["warm_iterations"] == 10


# -- defects -----------------------------------------------------------------------------------

def test_agents_train_stays_callable_after_the_submodule_is_imported():
    code = ("import urbannav_cli.agents as a\nimport urbannav_cli.agents.train\n"
            "from urbannav_cli.agents.train import env_snapshot\n"
            "assert callable(a.train) and a.train.__name__ == 'train' and not isinstance(a.train, type(a)), a.train\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_fail_is_typed_noreturn():
    import typing

    from urbannav_cli.common.errors import fail

    assert typing.get_type_hints(fail)["return"] is typing.NoReturn


def test_urbannav_progress_0_disables_the_bars(monkeypatch):
    from urbannav_cli.common.progress import make_progress

    monkeypatch.setenv("URBANNAV_PROGRESS", "0")
    assert make_progress().disable
    monkeypatch.delenv("URBANNAV_PROGRESS")
    assert not make_progress().disable


def test_dead_code_is_gone():
    import urbannav_cli.agents.ppo as ppo
    import urbannav_cli.common.config as config
    import urbannav_cli.report.cli as report_cli

    assert not hasattr(ppo, "OUTCOMES") and not hasattr(report_cli, "OUTPUTS") and not hasattr(config, "get")


def test_docstrings_cite_existing_sections_of_the_architecture_doc(repo):
    """Code cites docs/architecture.md by section title, never a document outside the repository."""
    import re

    titles = {line.lstrip("#").strip() for line in (repo / "docs" / "architecture.md").read_text().splitlines()
              if line.startswith(("## ", "### "))}  # sections and their subsections
    cited = []
    for path in (repo / "urbannav_cli").rglob("*.py"):
        text = path.read_text()
        assert "DESIGN §" not in text, f"{path}: cites DESIGN.md, which is not in the repository"
        cited += [(path.name, t) for t in re.findall(r'docs/architecture\.md,\s+"([^"]+)"', text)]
    assert len(cited) >= 8
    missing = [c for c in cited if c[1] not in titles]
    assert not missing, missing


def test_ruff_lint_is_clean(repo):
    """The [tool.ruff] rules of pyproject.toml hold over the whole repository (.ci/run runs the same)."""
    import shutil

    ruff = shutil.which("ruff", path=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    if ruff is None:
        pytest.skip("ruff is not installed (it comes with the test extras)")
    proc = subprocess.run([ruff, "check", "--no-cache", "."], cwd=repo, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
def _project_records(proj):
    """Records written from inside project ``proj`` with working-directory-relative paths (as Snakemake does)."""
    cfg = {"profile": "t", "paths": {"manifest": "data_manifest"}}
    (proj / "data" / "grid").mkdir(parents=True)
    (proj / "data" / "grid" / "a.h5").write_bytes(b"grid data")
    (proj / "data" / "raw.bin").write_bytes(b"raw case")
    (proj / "data" / "blocks.bin").write_bytes(b"blocks")
    write_record(cfg, "convert", {}, inputs=[Path("data/raw.bin")], outputs=[Path("data/grid")])
    write_record(cfg, "decompose", {}, inputs=[Path("data/grid")], outputs=[Path("data/blocks.bin")])
    return proj / "data_manifest"


def test_records_work_from_any_directory(tmp_path, monkeypatch):
    proj, elsewhere = tmp_path / "proj", tmp_path / "elsewhere"
    proj.mkdir()
    elsewhere.mkdir()
    monkeypatch.chdir(proj)
    manifest = _project_records(proj)
    rec = json.loads((manifest / "t" / "decompose.json").read_text())
    assert [f["path"] for f in rec["inputs"]] == ["data/grid/a.h5"]  # relative to the project root
    monkeypatch.chdir(elsewhere)
    for cmd in (["verify"], ["status"]):
        r = runner.invoke(app, ["data", *cmd, "--manifest", str(manifest)])
        assert r.exit_code == 0, r.output
        assert "missing" not in r.output and "stale" not in r.output
    r = runner.invoke(app, ["data", "lineage", str(proj / "data" / "blocks.bin"), "--manifest", str(manifest)])
    assert r.exit_code == 0 and r.output.index("decompose") < r.output.index("convert"), r.output
    monkeypatch.chdir(proj / "data" / "grid")  # below the project: the manifest is found without --manifest
    assert runner.invoke(app, ["data", "status"]).exit_code == 0
    (proj / "data" / "grid" / "a.h5").write_bytes(b"changed")
    r = runner.invoke(app, ["data", "verify", "--manifest", str(manifest)])
    assert r.exit_code == 1 and "data/grid/a.h5: changed" in r.output


def test_data_results_on_stdout_diagnostics_on_stderr(tmp_path):
    manifest = _project_records_subprocess(tmp_path)
    status = subprocess.run([sys.executable, "-m", "urbannav_cli.cli", "data", "status", "--manifest", str(manifest)],
                            capture_output=True, text=True, cwd=tmp_path)
    assert status.returncode == 0, status.stderr
    assert "t/convert: ok" in status.stdout and "t/decompose: ok" in status.stdout and "ok" not in status.stderr
    verify = subprocess.run([sys.executable, "-m", "urbannav_cli.cli", "data", "verify", "--manifest", str(manifest)],
                            capture_output=True, text=True, cwd=tmp_path)
    assert verify.returncode == 0 and "verify t: 2 files, 0 problems" in verify.stderr and verify.stdout == ""


def _project_records_subprocess(tmp_path):
    import os

    cwd = os.getcwd()
    try:
        os.chdir(tmp_path)
        return _project_records(tmp_path)
    finally:
        os.chdir(cwd)


def test_report_does_not_record_its_own_benchmark_file(tmp_path):
    from urbannav_cli.data import checks
    from urbannav_cli.report.metrics import benchmark_files, stage_times

    bench = tmp_path / "bench"
    bench.mkdir()
    (bench / "evaluate-straight.tsv").write_text("s\th:m:s\n12.5\t0:00:12\n")
    (bench / "report.tsv").write_text("s\th:m:s\n3.0\t0:00:03\n")  # from the previous run
    cfg = {"profile": "t", "paths": {"manifest": str(tmp_path / "manifest")}}
    out = tmp_path / "report.md"
    out.write_text("report")
    assert [p.name for p in benchmark_files(bench)] == ["evaluate-straight.tsv"]
    assert stage_times(bench) == {"evaluate-straight": 12.5}
    write_record(cfg, "report", {}, inputs=benchmark_files(bench), outputs=[out])
    (bench / "report.tsv").write_text("s\th:m:s\n4.0\t0:00:04\n")  # Snakemake writes it after the stage ran
    assert checks.status(tmp_path / "manifest" / "t") == {"report": "ok"}


def test_numba_and_llvmlite_are_declared_bounded_and_installed_in_range(repo):
    """simulate/lattice.py patches numba internals and flow/kernels.py imports llvmlite: both are
    declared with an upper bound, and the installed versions lie inside the declared range."""
    from importlib import metadata

    from packaging.requirements import Requirement

    try:
        import tomllib
    except ModuleNotFoundError:  # Python < 3.11
        pytest.skip("tomllib needs Python 3.11")
    deps = {Requirement(d).name: Requirement(d) for d in tomllib.loads((repo / "pyproject.toml").read_text())
            ["project"]["dependencies"]}
    for name in ("numba", "llvmlite"):
        assert name in deps, f"{name} is not declared in pyproject.toml"
        spec = deps[name].specifier
        assert any(s.operator in ("<", "<=", "==", "~=") for s in spec), f"{name}: no upper bound in {spec}"
        assert spec.contains(metadata.version(name)), f"{name} {metadata.version(name)} is outside {spec}"
