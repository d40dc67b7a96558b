"""The docs a newcomer reads: the README's shape, its links, and no internal work-period labels."""

from __future__ import annotations

import re
import subprocess

import pytest

# A measurement is dated or named by its commit, never by an internal work period (a word and a number).
WORK_PERIOD = re.compile(r"\b(session|sitting|sprint|work period)s?\s+#?\d+\b", re.IGNORECASE)
README_MAX_LINES = 250


def tracked_text_files(repo):
    out = subprocess.run(["git", "ls-files"], cwd=repo, capture_output=True, text=True)
    if out.returncode:
        pytest.skip("not a git checkout")
    suffixes = (".md", ".py", ".yaml", ".yml", ".smk", ".toml", ".rst", ".txt", ".cfg")
    return [repo / p for p in out.stdout.splitlines()
            if p.endswith(suffixes) or p in ("Snakefile", ".ci/run", "scripts/setup")]


def test_no_internal_work_period_labels_anywhere(repo):
    found = []
    for path in tracked_text_files(repo):
        if not path.is_file():
            continue
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if WORK_PERIOD.search(line) and path.name != "test_docs.py":
                found.append(f"{path.relative_to(repo)}:{number}: {line.strip()[:100]}")
    assert not found, "date a measurement or name its commit instead:\n" + "\n".join(found)


def test_the_pattern_finds_a_work_period_label():
    assert WORK_PERIOD.search("measured in Session" + " 12, load 2")  # split: the repository holds no label
    assert not WORK_PERIOD.search("a session's processes end when it stops")


def test_readme_is_short_and_its_local_links_resolve(repo):
    text = (repo / "README.md").read_text()
    assert len(text.splitlines()) <= README_MAX_LINES
    for heading in ("## Quick start", "## The pipeline", "## Running on a cluster", "## The environment",
                    "## Results", "## Speed", "## Read on"):
        assert heading in text, heading
    broken = [t for t in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
              if not t.startswith(("http://", "https://")) and not (repo / t).exists()]
    assert not broken, broken


@pytest.mark.parametrize("page", ["docs/index.md", "docs/pipeline.md", "docs/env.md", "docs/flow.md",
                                  "docs/evaluation.md", "docs/agents.md", "docs/architecture.md",
                                  "results/study/README.md", "results/default/README.md",
                                  "results/paper-local/README.md", "results/recipe-speed/README.md"])
def test_local_links_of_the_docs_resolve(repo, page):
    path = repo / page
    text = path.read_text()
    broken = [t for t in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
              if not t.startswith(("http://", "https://", "mailto:")) and not (path.parent / t).exists()]
    assert not broken, broken


def test_readme_results_table_is_the_committed_regime_map(repo):
    """The README's results table is what `urbannav regimes` renders from the committed
    results/regimes/regimes.json, every number of it (report.regimes.readme_block)."""
    import json

    from urbannav_cli.report.regimes import README_BEGIN, README_END, readme_block

    regimes = json.loads((repo / "results" / "regimes" / "regimes.json").read_text())
    text = (repo / "README.md").read_text()
    block = README_BEGIN + text.split(README_BEGIN, 1)[1].split(README_END, 1)[0] + README_END
    assert block == readme_block(regimes)
    assert text.index(README_BEGIN) < text.index("## Speed")  # in the results section
