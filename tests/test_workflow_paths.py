"""Any path works in the workflow: every path a rule puts into a shell command is quoted (Snakemake's
``{x:q}``), so data, results and manifest folders whose names hold a space or an apostrophe run like
any other. Three checks: the rule files themselves (every placeholder of every ``shell:`` quoted), the
commands a dry run of each profile prints (every path one shell word), and the smoke profile's data
stages run for real under such a folder."""

from __future__ import annotations

import ast
import re
import shlex
import string
import subprocess

import pytest
import yaml

from test_workflow import ROOT, SNAKEMAKE, _env, _run, _workdir, _write, needs_snakemake

# A folder name a shell splits (the space) and leaves unbalanced (the apostrophe).
ODD_DIR = "my data's dir"
ODD_DATA = "the flow's data"  # the dataset's own folder: logs/data/<its name>/config.yaml is the data stages' config
RULE_FILES = [ROOT / "Snakefile", *sorted((ROOT / "workflow" / "rules").glob("*.smk"))]
# Placeholders left unquoted on purpose: integers, and the MPI launcher, a command line of its own
# (the slurm profile's `srun`; a site may need `srun --mpi=pmix`), which must split into words.
UNQUOTED = {"threads", "resources.tasks", "resources.mpi"}


def _shell_strings(path) -> list[tuple[int, str]]:
    """(line, command template) of every ``shell:`` directive in a Snakefile: its string literals,
    one per line (the rules' style), concatenated."""
    lines = path.read_text().splitlines()
    found = []
    for i, line in enumerate(lines):
        head, sep, rest = line.partition("shell:")
        if not sep or head.strip() or line.lstrip().startswith("#"):
            continue
        parts, j = ([rest.strip()] if rest.strip() else []), i + 1
        while not parts or (j < len(lines) and lines[j].strip()[:1] in ("'", '"')):
            parts.append(lines[j].strip())
            j += 1
        found.append((i + 1, "".join(ast.literal_eval(p) for p in parts)))
    return found


def test_every_shell_placeholder_is_quoted():
    """Every ``{...}`` of every shell command in the rule files ends in ``:q`` (but :data:`UNQUOTED`),
    so a new rule that puts a path in unquoted fails here, in the fast tier."""
    shells = [(path, line, cmd) for path in RULE_FILES for line, cmd in _shell_strings(path)]
    directives = sum(bool(re.match(r"\s+shell:", line)) for path in RULE_FILES for line in path.read_text().splitlines())
    assert shells and len(shells) == directives, shells  # every rule's command was found
    unquoted = [f"{path.name}:{line}: {{{field}}}" for path, line, cmd in shells
                for _, field, spec, _ in string.Formatter().parse(cmd)
                if field is not None and field not in UNQUOTED and not (spec or "").endswith("q")]
    assert not unquoted, "shell placeholders without :q:\n" + "\n".join(unquoted)


def _odd_paths(tmp_path):
    """The folder with an odd name, and a config putting every configurable path of the run in it."""
    base = tmp_path / ODD_DIR
    base.mkdir()
    paths = {"data": str(base / ODD_DATA), "results": str(base / "results"), "manifest": str(base / "manifest")}
    return base, paths


def _commands(stdout: str) -> list[str]:
    """The shell commands a ``-n -p`` run prints, rule all's ``None`` left out. Each is the rest of
    its ``Shell command:`` line: the rules' commands are one line each, and what may follow one
    ("Would remove temporary output ...") is Snakemake's, not the command's."""
    commands = [line.split("Shell command:", 1)[1].strip() for line in stdout.splitlines()
                if line.startswith("Shell command:")]
    return [command for command in commands if command != "None"]


def _split_odd_words(command: str, base, legit) -> list[str]:
    """The words of ``command`` (as bash splits them) that hold part of an odd path without being one
    whole path under ``legit``; an unbalanced quote raises ValueError, as bash fails on it."""
    words = shlex.split(command)
    odd = [w for w in words if " " in w or "'" in w or str(base.parent) in w]
    return [w for w in odd if not w.startswith(legit)]


@needs_snakemake
@pytest.mark.parametrize("configfile", [None, "config/smoke.yaml", "config/paper-local.yaml", "config/study.yaml",
                                        "config/paper.yaml"])
def test_every_planned_command_keeps_each_path_one_word(tmp_path, configfile):
    """`snakemake -n -p --forceall` of each profile with paths.data, paths.results, paths.manifest (and
    paper's paths.case) under a folder named "my data's dir": every command parses as a shell would,
    and each path is one word (the study profile adds the zero-shot and second-realisation rules, the
    paper profile a user's case)."""
    base, paths = _odd_paths(tmp_path)
    work = _workdir(base)
    if configfile == "config/paper.yaml":
        case = base / "user's case" / "urban.nek5000"
        case.parent.mkdir()
        case.write_text("")
        paths["case"] = str(case)
    over = _write(tmp_path / "over.yaml", {"paths": paths})
    profiles = [configfile] if configfile else []
    proc = _run(work, "-n", "-p", "--forceall", "--cores", "2", "--configfile", *profiles, str(over))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    commands = _commands(proc.stdout)
    jobs = [line for line in proc.stdout.splitlines() if line.startswith("rule ") and line != "rule all:"]
    assert commands and len(commands) == len(jobs), proc.stdout
    assert all(str(tmp_path) in command for command in commands), commands  # each one does use the odd folder
    legit = (f"{base}/", f"logs/data/{ODD_DATA}/")
    broken = []
    for command in commands:
        try:
            split = _split_odd_words(command, base, legit)
        except ValueError as exc:  # an unbalanced quote: bash stops with "unexpected EOF"
            broken.append(f"{exc}: {command}")
        else:
            broken += [f"paths split into {split}: {command}"] if split else []
    assert not broken, f"{len(broken)} of {len(commands)} commands:\n" + "\n".join(broken)


@needs_snakemake
@pytest.mark.slow  # the smoke profile's data stages and a baseline evaluation: about a minute
@pytest.mark.timeout(900)
def test_smoke_data_stages_run_under_a_folder_with_a_space_and_an_apostrophe(tmp_path):
    """simulate -> convert -> decompose -> index, then the straight-line evaluation, of the smoke
    profile with its data, results and manifest in "my data's dir" (the workflow copy there too): every
    stage runs, writes its records there, and `urbannav data verify` finds them intact."""
    base, paths = _odd_paths(tmp_path)
    work = _workdir(base)
    over = _write(base / "site's paths.yaml", {"paths": paths})
    data, results = base / ODD_DATA, base / "results"
    targets = [str(data / "index"), str(results / "eval" / "straight.csv")]
    proc = subprocess.run([SNAKEMAKE, *targets, "--cores", "2", "--configfile", "config/smoke.yaml", str(over)],
                          cwd=work, capture_output=True, text=True, env=_env(), timeout=880)
    logs = "\n".join(f"--- {p}\n{p.read_text()[-1500:]}" for p in sorted((work / "logs").rglob("*.log")))
    assert proc.returncode == 0, proc.stderr[-4000:] + logs
    assert (data / "index").is_dir() and (results / "eval" / "straight.csv").stat().st_size > 0
    assert {"simulate", "convert", "decompose", "index", "evaluate_straight"} <= \
        {p.stem for p in (work / "logs" / "smoke").glob("*.log")}
    records = {p.stem for p in (base / "manifest" / "smoke").glob("*.json")}
    assert {"simulate", "convert", "decompose", "index", "evaluate-straight"} <= records, records
    verify = subprocess.run(["urbannav", "data", "verify", "--manifest", paths["manifest"]], cwd=work,
                            capture_output=True, text=True, env=_env())
    assert verify.returncode == 0, verify.stdout + verify.stderr
    assert yaml.safe_load((work / "logs" / "data" / ODD_DATA / "config.yaml").read_text())["paths"] == paths
