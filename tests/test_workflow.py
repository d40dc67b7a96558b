"""The Snakemake workflow: lint-clean; a dry run plans every stage for each runnable profile; the
Slurm submission of the MPI `convert` job (captured with a stand-in `sbatch`); rerun triggers that
ignore execution knobs; the merged config every job reads; streaming logs; MPI that fails to start."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from nek_samples import HEMI, needs_samples

SNAKEMAKE = shutil.which("snakemake", path=str(Path(sys.executable).parent)) or shutil.which("snakemake")
needs_snakemake = pytest.mark.skipif(SNAKEMAKE is None, reason="snakemake not installed")
ROOT = Path(__file__).resolve().parents[1]


def _env(**extra):
    return dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}", **extra)


def _run(repo, *args, env=None):
    return subprocess.run([SNAKEMAKE, *args], cwd=repo, capture_output=True, text=True, env=env or _env(),
                          timeout=300)


def _workdir(tmp_path) -> Path:
    """A copy of the workflow (Snakefile, rules, profiles, schemas, profiles' YAML) in ``tmp_path``,
    so Snakemake's metadata, logs/ and outputs stay out of the repository."""
    work = tmp_path / "wf"
    work.mkdir()
    shutil.copy(ROOT / "Snakefile", work)
    shutil.copytree(ROOT / "workflow", work / "workflow")
    shutil.copytree(ROOT / "config", work / "config")
    return work


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def _planned(stdout: str) -> list[str]:
    """Names of the rules a dry run would run."""
    return [line.split()[1].rstrip(":") for line in stdout.splitlines() if line.startswith(("rule ", "localrule "))]


@needs_snakemake
def test_lint_is_clean(repo):
    proc = _run(repo, "--lint")
    assert proc.returncode == 0, proc.stdout + proc.stderr


@needs_snakemake
@pytest.mark.parametrize("configfile", [None, "config/smoke.yaml", "config/paper-local.yaml"])
def test_dry_run_plans_all_stages(repo, configfile):
    # --forceall: plan every job whatever outputs this working tree already has
    args = ["-n", "--forceall", "--cores", "2"] + (["--configfile", configfile] if configfile else [])
    proc = _run(repo, *args)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for rule in ("simulate", "convert", "decompose", "index", "train", "zermelo", "zermelo_model", "evaluate_agent",
                 "evaluate_zermelo", "evaluate_straight", "influence_agent", "influence", "report"):
        assert f"rule {rule}:" in proc.stdout or f"\n{rule} " in proc.stdout, f"{rule} not planned"
    if configfile == "config/paper-local.yaml":  # grid.temporary: a temp() grid is no target of rule all
        targets = proc.stdout.split("rule all:")[1].split("\n")[1]
        assert "data/paper-local/blocks" in targets and "data/paper-local/grid" not in targets, targets


@needs_snakemake
@pytest.mark.parametrize("configfile, results, regime", [("config/multi.yaml", "results/multi", "tailwind-v1"),
                                                       ("config/multi-paper.yaml", "results/multi-paper", "tailwind-v2")])
def test_the_multi_profile_plans_the_airspace_study(repo, configfile, results, regime):
    """config/multi.yaml and config/multi-paper.yaml: the variants trained together, every run and
    every run trained alone (the regime study's, zero-shot) on the N-UAV sets, the Zermelo plans made
    alone (replayed, and re-planned around the others) and the straight line flown together, and the
    airspace report; none of the single-UAV evaluations."""
    proc = _run(repo, "-n", "--forceall", "--cores", "2", "--configfile", configfile)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    planned = _planned(proc.stdout)
    assert planned.count("train") == 6 and planned.count("evaluate_airspace_agent") == 12
    assert planned.count("evaluate_airspace_baseline") == 3 and "zermelo_airspace" in planned and "report" in planned
    for rule in ("evaluate_agent", "evaluate_zermelo", "evaluate_straight", "influence", "zermelo"):
        assert rule not in planned, rule
    for name in ("mlp_s1", "gtrxl_s0", "flow-gtrxl_s1"):
        assert f"results/regimes/{regime}/train/{name}" in proc.stdout  # the zero-shot runs' checkpoints
        assert f"{results}/airspace/alone/{name}.csv" in proc.stdout
        assert f"{results}/airspace/together/{name}.csv" in proc.stdout
    alone = _run(repo, f"{results}/airspace/alone/mlp_s0.csv", "-n", "-p", "--forceall", "--cores", "2",
                 "--configfile", configfile)
    assert "urbannav evaluate-airspace" in alone.stdout and " --alone " in alone.stdout, alone.stdout + alone.stderr
    mpc = _run(repo, f"{results}/airspace/zermelo-mpc.csv", "-n", "-p", "--forceall", "--cores", "2",
               "--configfile", configfile)
    assert "rule zermelo_airspace:" in mpc.stdout, mpc.stdout + mpc.stderr
    assert f"--method zermelo-mpc --plans {results}/zermelo_plans_airspace" in mpc.stdout, mpc.stdout


@needs_snakemake
@pytest.mark.slow
def test_slurm_convert_asks_for_one_cpu_per_rank(tmp_path):
    """The repo's slurm profile + the paper profile: the real plugin builds the sbatch line, a
    stand-in `sbatch` records it. 32 ranks must ask for 32 CPUs (not 32 x 32) and 32 x 4000 MB."""
    pytest.importorskip("snakemake_executor_plugin_slurm")
    work = _workdir(tmp_path)
    bin_dir, capture = _stand_in_slurm(tmp_path)
    case = tmp_path / "urban.nek5000"
    case.write_text("")
    over = _write(tmp_path / "over.yaml", {"paths": {"case": str(case), "data": str(tmp_path / "data"),
                                                     "results": str(tmp_path / "results")}})
    env = _env(SBATCH_CAPTURE=str(capture))
    env["PATH"] = f"{bin_dir}:{env['PATH']}"
    proc = _run(work, "--profile", "workflow/profiles/slurm", "--configfile", "config/paper.yaml", str(over),
                "--until", "convert", env=env)
    assert capture.exists(), proc.stdout + proc.stderr
    argv = capture.read_text().splitlines()
    ranks = yaml.safe_load((ROOT / "config" / "paper.yaml").read_text())["grid"]["mpi_ranks"]
    assert ranks == 32
    assert f"--ntasks={ranks}" in argv
    assert "--cpus-per-task=1" in argv
    mem_per_cpu = int(argv[argv.index("--mem-per-cpu") + 1])
    assert ranks * 1 * mem_per_cpu <= 200_000  # MB in all: 128 GB, not 4 TB
    assert "--ntasks-per-node" not in " ".join(argv)
    # the job itself starts the ranks with the mpi resource, stated once (grid.mpi_ranks)
    assert f"srun -n {ranks} urbannav convert" in proc.stdout + proc.stderr


def _stand_in_slurm(tmp_path) -> tuple[Path, Path]:
    """A bin folder whose `sbatch` records its argv into the returned file and fails (so nothing is
    submitted), with the other Slurm tools the plugin calls answering as the profile expects."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    capture = tmp_path / "sbatch.argv"
    (bin_dir / "sbatch").write_text('#!/bin/sh\nprintf "%s\\n" "$@" > "$SBATCH_CAPTURE"\nexit 1\n')
    (bin_dir / "sacctmgr").write_text("#!/bin/sh\necho your_account\n")  # the profile's account
    for tool in ("sinfo", "sacct", "squeue", "scontrol", "sshare"):
        (bin_dir / tool).write_text("#!/bin/sh\nexit 0\n")
    for tool in bin_dir.iterdir():
        tool.chmod(0o755)
    return bin_dir, capture


def _job_resources(stdout: str) -> list[tuple[str, dict]]:
    """(rule, {resource: value}) of every job a dry run prints (``resources: a=1, b=x, ...``)."""
    jobs, rule = [], None
    for line in stdout.splitlines():
        if line.startswith(("rule ", "localrule ")):
            rule = line.split()[1].rstrip(":")
        elif line.strip().startswith("resources:") and rule is not None:
            items = (kv.split("=", 1) for kv in line.split(":", 1)[1].split(", "))
            jobs.append((rule, {k.strip(): v.strip() for k, v in items}))
            rule = None
    return jobs


def _paper_on_slurm(work, tmp_path, device, *args, env=None):
    """The paper profile through the slurm profile, with paths.case at a real Nek5000 series (the
    hemi sample) and agents.device given, as a user on a cluster runs it."""
    over = _write(tmp_path / f"site_{device}.yaml", {"paths": {"case": str(HEMI / "hemi.nek5000")},
                                                     "agents": {"device": device}})
    return _run(work, *args, "--profile", "workflow/profiles/slurm", "--configfile", "config/paper.yaml", str(over),
                env=env)  # targets first: --configfile takes every word after it


@needs_snakemake
@needs_samples
@pytest.mark.slow
def test_slurm_plans_every_paper_job_with_sized_resources(tmp_path):
    """`snakemake -n --profile workflow/profiles/slurm --configfile config/paper.yaml` with a real case
    plans every job, each with memory and a runtime sized by the profile: one MPI task per convert rank
    with memory per rank, training with room for its dense train split (250^3 x 200 snapshots x 12 B)
    and a GPU exactly when agents.device is cuda."""
    pytest.importorskip("snakemake_executor_plugin_slurm")
    from urbannav_cli.common.config import deep_merge, defaults

    work = _workdir(tmp_path)
    paper = yaml.safe_load((ROOT / "config" / "paper.yaml").read_text())
    merged = deep_merge(defaults(), paper)
    for device, gpus in (("cuda", "1"), ("auto", "0")):
        proc = _paper_on_slurm(work, tmp_path, device, "-n")
        assert proc.returncode == 0, proc.stdout + proc.stderr
        jobs = _job_resources(proc.stdout)
        rules = sorted({rule for rule, _ in jobs})
        assert rules == sorted(["all", "convert", "decompose", "index", "train", "zermelo", "zermelo_model",
                                "evaluate_agent", "evaluate_zermelo", "evaluate_straight", "influence_agent", "influence",
                                "report"])
        runs = len(paper["agents"]["seeds"]) * 3
        assert sum(rule == "train" for rule, _ in jobs) == runs
        for rule, res in jobs:
            if rule == "all":
                continue
            assert 1000 <= int(res["mem_mb"]) <= 256_000, (rule, res)
            assert 10 <= int(res["runtime"]) <= 24 * 60, (rule, res)
        convert = dict(jobs)["convert"]
        ranks = paper["grid"]["mpi_ranks"]
        assert convert["tasks"] == str(ranks) and convert["mpi"] == "srun" and convert["cpus_per_task"] == "1"
        assert 1000 <= int(convert["mem_mb_per_cpu"]) <= 8000
        lo, hi = merged["snapshots"]["train"]
        dense_mb = math.prod(merged["grid"]["shape"]) * 12 * (hi - lo) / 2**20
        # the paper's train split (37.5 GB dense) exceeds flow.dense_max_mb: the job flies on the block
        # pool, so it asks for the pool plus the process, not the dense split
        assert dense_mb > merged["flow"]["dense_max_mb"]
        lo, hi = merged["snapshots"]["test"]
        test_mb = math.prod(merged["grid"]["shape"]) * 12 * (hi - lo) / 2**20
        # the test split (17.9 GB) fits it: evaluation and Zermelo (the clairvoyant model needs the whole
        # split) ask for it dense; the influence diagnostic's three dense copies would not, so it flies on
        # the pool with steady variants of one snapshot's blocks, and asks for far less
        assert test_mb <= merged["flow"]["dense_max_mb"] < 3 * test_mb
        for rule, res in jobs:
            if rule == "train":
                assert res["gpu"] == gpus, (device, res)
                assert merged["flow"]["pool_mb"] < int(res["mem_mb"]) < dense_mb
                assert int(res["runtime"]) > 60  # 20 M steps: hours, not the default minutes
            if rule in ("evaluate_agent", "evaluate_zermelo", "evaluate_straight", "zermelo", "zermelo_model"):
                assert test_mb < int(res["mem_mb"]) < 2 * test_mb, (rule, res)
            if rule in ("influence_agent", "influence"):
                assert merged["flow"]["pool_mb"] < int(res["mem_mb"]) < test_mb, (rule, res)
        # the same rules on the default profile ask for far less
        proc = _run(work, "-n", "--forceall", "--cores", "2")
        small = dict(_job_resources(proc.stdout))
        assert int(small["train"]["mem_mb"]) < 8000 and int(small["convert"]["mem_mb"]) < 8000


@needs_snakemake
@needs_samples
@pytest.mark.slow
def test_slurm_train_job_asks_for_its_gpu_cpus_and_time(tmp_path):
    """The sbatch line the real plugin builds for a paper training job (stand-in `sbatch`): one GPU
    with agents.device cuda, 16 CPUs that the job's numba/OpenMP threads use, the rule's runtime and
    memory."""
    pytest.importorskip("snakemake_executor_plugin_slurm")
    work = _workdir(tmp_path)
    (work / "data" / "paper" / "index").mkdir(parents=True)  # the input, as if the data stages had run
    bin_dir, capture = _stand_in_slurm(tmp_path)
    env = _env(SBATCH_CAPTURE=str(capture))
    env["PATH"] = f"{bin_dir}:{env['PATH']}"
    proc = _paper_on_slurm(work, tmp_path, "cuda", "results/paper/train/lstm_s0", "--allowed-rules", "train",
                           env=env)
    assert capture.exists(), proc.stdout + proc.stderr
    argv = capture.read_text().splitlines()
    assert "--gpus=1" in argv and "--cpus-per-task=16" in argv, argv
    # memory: the 2 GB block pool plus the process (the 37.5 GB dense split is not loaded, flow.dense_max_mb)
    assert int(argv[argv.index("-t") + 1]) > 60 and 2048 < int(argv[argv.index("--mem") + 1]) < 37_500
    assert "OMP_NUM_THREADS=16 NUMBA_NUM_THREADS=16 urbannav train" in proc.stdout + proc.stderr


def _train_jobs(stdout: str) -> dict[str, dict]:
    """{output: {"priority": int, "threads": int}} of every train job a ``-n -p`` dry run prints."""
    jobs, current = {}, None
    for line in stdout.splitlines():
        if line.startswith("rule "):
            current = {} if line.startswith("rule train:") else None
        elif current is not None and line.strip().startswith("output:"):
            jobs[line.split(":", 1)[1].strip()] = current
        elif current is not None and line.strip().startswith("priority:"):
            current["priority"] = int(line.split(":", 1)[1])
        elif current is not None and "urbannav train" in line:
            current["threads"] = int(line.split("NUMBA_NUM_THREADS=")[1].split()[0])
    return jobs


@needs_snakemake
@pytest.mark.parametrize("torch_threads", [None, 2])
def test_local_trainings_take_their_torch_threads_and_the_longest_starts_first(tmp_path, torch_threads):
    """On 2 local cores a training job asks for agents.torch_threads cores (1 by default, so two run
    at once) and the flow-aware run, the longest, has the highest priority."""
    work = _workdir(tmp_path)
    args = ["-n", "-p", "--forceall", "--cores", "2", "--allowed-rules", "train"]
    if torch_threads:
        args += ["--configfile", str(_write(tmp_path / "t.yaml", {"agents": {"torch_threads": torch_threads}}))]
    (work / "data" / "default" / "index").mkdir(parents=True)
    proc = _run(work, *[f"results/default/train/{v}_s0" for v in ("lstm", "gtrxl", "flow-gtrxl")], *args)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    jobs = _train_jobs(proc.stdout)
    assert sorted(jobs) == [f"results/default/train/{v}_s0" for v in ("flow-gtrxl", "gtrxl", "lstm")], jobs
    assert {job["threads"] for job in jobs.values()} == {torch_threads or 1}, jobs
    flow = jobs.pop("results/default/train/flow-gtrxl_s0")["priority"]
    assert all(flow > job["priority"] for job in jobs.values()), jobs


@needs_snakemake
@pytest.mark.parametrize("cores", [2, 4])
def test_local_planning_and_evaluation_jobs_take_half_the_cores(tmp_path, cores):
    """Zermelo, evaluation and influence jobs ask for half the cores (and run that many numba threads),
    so on 2 cores they run beside a one-core training instead of waiting for every core."""
    work = _workdir(tmp_path)
    (work / "data" / "default" / "index").mkdir(parents=True)
    proc = _run(work, "results/default/zermelo_plans", "results/default/eval/straight.csv", "-n", "-p", "--forceall",
                "--cores", str(cores), "--allowed-rules", "zermelo", "evaluate_straight")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    commands = [line for line in proc.stdout.splitlines() if "urbannav zermelo" in line or "urbannav evaluate" in line]
    assert len(commands) == 2 and all(f"NUMBA_NUM_THREADS={cores // 2} " in c for c in commands), commands


def _touch_pipeline(work, configfile, targets):
    """Mark the smoke pipeline's outputs up to ``targets`` as made by this workflow (empty outputs,
    metadata recorded by ``snakemake --touch``), without running a stage."""
    for d in ("data/smoke/case", "data/smoke/grid", "data/smoke/blocks", "data/smoke/index"):
        (work / d).mkdir(parents=True, exist_ok=True)
    bench = work / "logs/smoke/bench"
    bench.mkdir(parents=True, exist_ok=True)
    for stage in ("simulate", "convert", "decompose", "index", "train_lstm_s0"):
        (bench / f"{stage}.tsv").touch()
    (work / "results/smoke/train/lstm_s0").mkdir(parents=True, exist_ok=True)
    proc = _run(work, *targets, "--touch", "-F", "--cores", "1", "--configfile", configfile)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@needs_snakemake
def test_execution_knobs_do_not_rerun_finished_work(tmp_path):
    """Other jobs' seeds, thread counts, mpi_ranks and the MPI launcher (SLURM_JOB_ID) leave finished
    jobs alone; a setting a job reads reruns it and what follows, and nothing before it."""
    work = _workdir(tmp_path)
    targets = ["data/smoke/index", "results/smoke/train/lstm_s0"]
    _touch_pipeline(work, "config/smoke.yaml", targets)
    proc = _run(work, *targets, "-n", "--cores", "1", "--configfile", "config/smoke.yaml")
    assert _planned(proc.stdout) == [], proc.stdout
    knobs = _write(tmp_path / "knobs.yaml", {"grid": {"mpi_ranks": 3}, "zermelo": {"threads": 1},
                                             "agents": {"seeds": [0, 1, 2], "torch_threads": 2},
                                             "flow": {"pool_mb": 32}})
    proc = _run(work, *targets, "-n", "--cores", "1", "--configfile", "config/smoke.yaml", str(knobs),
                env=_env(SLURM_JOB_ID="123"))
    assert proc.returncode == 0 and _planned(proc.stdout) == [], proc.stdout + proc.stderr
    shape = _write(tmp_path / "shape.yaml", {"grid": {"shape": [44, 19, 13]}})
    proc = _run(work, *targets, "-n", "--cores", "1", "--configfile", "config/smoke.yaml", str(shape))
    assert sorted(_planned(proc.stdout)) == ["convert", "decompose", "index", "train"], proc.stdout
    assert "Params have changed" in proc.stdout
    thrust = _write(tmp_path / "thrust.yaml", {"agents": {"ppo": {"thrust_init": 0.5}}})  # the default, spelt out
    proc = _run(work, *targets, "-n", "--cores", "1", "--configfile", "config/smoke.yaml", str(thrust))
    assert _planned(proc.stdout) == [], proc.stdout
    thrust.write_text(yaml.safe_dump({"agents": {"ppo": {"thrust_init": 0.0}}}))  # the neutral value: another recipe
    proc = _run(work, *targets, "-n", "--cores", "1", "--configfile", "config/smoke.yaml", str(thrust))
    assert _planned(proc.stdout) == ["train"], proc.stdout
    steps = _write(tmp_path / "steps.yaml", {"env": {"max_steps": 50}})
    proc = _run(work, *targets, "-n", "--cores", "1", "--configfile", "config/smoke.yaml", str(steps))
    assert _planned(proc.stdout) == ["train"], proc.stdout


@needs_snakemake
def test_every_job_reads_the_merged_config(tmp_path):
    """`--configfile smoke.yaml override.yaml --config ...`: every stage's shell command reads one
    file holding defaults <- smoke <- override <- --config, exactly what Snakemake planned with (the
    data stages read their copy keyed by the data directory, logs/data/smoke/config.yaml, with the
    same content)."""
    from urbannav_cli.common.config import deep_merge, defaults, load_config

    work = _workdir(tmp_path)
    override = _write(tmp_path / "override.yaml", {"evaluate": {"n_pairs": 7}, "env": {"max_steps": 60}})
    proc = _run(work, "-n", "-p", "--cores", "2", "--config", "profile=smoke", "--configfile", "config/smoke.yaml",
                str(override))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    merged = work / "logs" / "smoke" / "config.yaml"
    commands = [line for line in proc.stdout.splitlines() if "urbannav " in line and line.startswith("Shell")]
    assert len(commands) >= 10
    data_stages = ("urbannav simulate", "urbannav convert", "urbannav decompose", "urbannav index")
    for line in commands:
        path = "logs/data/smoke" if any(stage in line for stage in data_stages) else "logs/smoke"
        assert f"--config {path}/config.yaml " in line, line
    assert (work / "logs" / "data" / "smoke" / "config.yaml").read_text() == merged.read_text()
    cfg = load_config(merged)
    smoke = yaml.safe_load((ROOT / "config" / "smoke.yaml").read_text())
    assert cfg == deep_merge(deep_merge(defaults(), smoke), yaml.safe_load(override.read_text()))
    assert cfg["evaluate"]["n_pairs"] == 7 and cfg["snapshots"]["count"] == 12
    # a replanning with the same config leaves the file as it is (jobs on a cluster re-parse it)
    stamp = merged.stat().st_mtime_ns
    time.sleep(0.05)
    proc = _run(work, "-n", "--cores", "2", "--configfile", "config/smoke.yaml", str(override))
    assert proc.returncode == 0 and merged.stat().st_mtime_ns == stamp


@needs_snakemake
def test_a_profile_reusing_a_dataset_gives_its_data_stages_the_datasets_profile(tmp_path):
    """config/study.yaml reads data/default: a data stage it reruns records under the dataset's
    profile (data_manifest/default), not in a second copy under its own, so two runs at once (one
    per profile), which share logs/data/<dataset>/config.yaml, give the data stages one profile.
    Every other stage keeps its own profile; without records of the dataset, the run's profile."""
    work = _workdir(tmp_path)
    reuser = _write(tmp_path / "reuser.yaml", {"profile": "reuser", "paths": {"results": "results/reuser"}})
    data_cfg, own_cfg = work / "logs" / "data" / "smoke" / "config.yaml", work / "logs" / "reuser" / "config.yaml"
    proc = _run(work, "-n", "--cores", "1", "--configfile", "config/smoke.yaml", str(reuser))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert yaml.safe_load(data_cfg.read_text())["profile"] == "reuser"  # nobody has recorded data/smoke yet
    owner = work / "data_manifest" / "smoke"
    owner.mkdir(parents=True)
    (owner / "simulate.json").write_text(json.dumps({"stage": "simulate", "outputs": [
        {"path": "data/smoke/case/urban.nek5000", "sha256": "0" * 64, "size": 1}]}))
    proc = _run(work, "-n", "--cores", "1", "--configfile", "config/smoke.yaml", str(reuser))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    data = yaml.safe_load(data_cfg.read_text())
    assert data["profile"] == "smoke" and yaml.safe_load(own_cfg.read_text())["profile"] == "reuser"
    assert {k: v for k, v in data.items() if k != "profile"} == \
        {k: v for k, v in yaml.safe_load(own_cfg.read_text()).items() if k != "profile"}


STREAM_SCRIPT = """
import sys, time
from pathlib import Path
from urbannav_cli.cli import line_buffer_std_streams
from urbannav_cli.common.progress import make_progress, summary
line_buffer_std_streams()
print("stage started")
go = Path(sys.argv[1])
with make_progress() as progress:
    task = progress.add_task("demo", total=4)
    for _ in range(4):
        progress.advance(task)
        while not go.exists():  # the test releases the stage once it has seen the log grow
            time.sleep(0.02)
summary("demo", "done")
"""


def test_log_has_content_while_the_stage_runs(tmp_path):
    """stdout and stderr redirected to one file (as the rules do): the stage's first lines and its
    progress reach the file while the stage is still running, not at exit."""
    log, go = tmp_path / "stage.log", tmp_path / "go"
    with open(log, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-c", STREAM_SCRIPT, str(go)], stdout=fh, stderr=subprocess.STDOUT,
                                cwd=tmp_path, env=_env(PYTHONPATH=str(ROOT)))
    try:
        deadline = time.monotonic() + 120
        while "demo: 1/4" not in log.read_text() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        text = log.read_text()
        assert proc.poll() is None, text  # still blocked: the content came while it ran
        assert "stage started" in text and "demo: 0/4" in text and "demo: 1/4" in text, text
    finally:
        go.touch()
        proc.wait(timeout=60)
    assert proc.returncode == 0
    text = log.read_text()
    assert "demo: 4/4 (100 %)" in text and "demo: done" in text


@needs_samples
@pytest.mark.parametrize("var", ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "SLURM_STEP_NUM_TASKS"])
def test_mpi_that_did_not_start_is_an_error(tmp_path, var):
    """A launcher that started 4 ranks, and mpi4py sees a world of 1: one-line error, exit 1, no output
    (instead of 4 processes each converting every snapshot)."""
    urbannav = Path(sys.executable).parent / "urbannav"
    if not urbannav.exists():
        pytest.skip("the urbannav console script is not installed in this environment")
    out = tmp_path / "grid"
    proc = subprocess.run([str(urbannav), "convert", "--config", str(ROOT / "config" / "smoke.yaml"),
                           "--case", str(HEMI / "hemi.nek5000"), "--out", str(out)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300, env=_env(**{var: "4"}))
    assert proc.returncode == 1
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert errors == [f"error: MPI did not start: {var}=4 but mpi4py sees a world of 1 rank(s); build mpi4py "
                      "against the launcher's MPI (README: 'MPI on a cluster')"], proc.stderr
    assert not out.exists()


@needs_snakemake
def test_a_regime_condition_plans_the_trained_runs_only(tmp_path):
    """The paper regime's profile flies its agents zero-shot in the other regimes: one table per trained
    run and regime condition, no baseline there, each with the regime's profile as an input."""
    work = _workdir(tmp_path)
    proc = _run(work, "-n", "--forceall", "--cores", "2", "--configfile", "config/regimes/tailwind-v2.yaml")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    cfg = yaml.safe_load((work / "config" / "regimes" / "tailwind-v2.yaml").read_text())
    runs = sum(len(v["seeds"]) for v in cfg["agents"]["variants"].values())
    conditions = cfg["evaluate"]["zero_shot"]
    assert _planned(proc.stdout).count("evaluate_zero_shot") == runs * len(conditions)
    jobs = proc.stdout.split("rule evaluate_zero_shot:")[1:]
    for job in jobs:
        output = job.split("output: ")[1].split("\n")[0]
        condition = output.split("/zeroshot/")[1].split("/")[0]
        assert condition in conditions and "zermelo" not in output and "straight" not in output, output
        assert cfg["evaluate"]["conditions"][condition]["regime"] in job.split("output: ")[0], job[:300]
