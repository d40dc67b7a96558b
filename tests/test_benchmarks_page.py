"""docs/benchmarks.md is what the committed benchmark records say, and every benchmark leaves one."""

from __future__ import annotations

import json

import pytest


@pytest.fixture
def gen(repo_script):
    return repo_script("docs/gen_benchmarks_page.py")


def test_the_benchmarks_page_is_rendered_from_the_committed_records(gen):
    records = gen.load_records()
    assert records, "no benchmark records committed under results/benchmarks/"
    assert gen.PAGE.read_text() == gen.render(records), "docs/benchmarks.md is stale: run python docs/gen_benchmarks_page.py"


def test_the_readme_speed_table_is_rendered_from_the_committed_records(gen):
    text = gen.README.read_text()
    assert gen.with_readme_table(text, gen.readme_table(gen.load_records())) == text, \
        "the README's speed table is stale: run python docs/gen_benchmarks_page.py"
    assert "×" in text.split(gen.README_BEGIN, 1)[1].split(gen.README_END, 1)[0]


def test_every_headline_ratio_is_its_figure_against_its_same_run_reference(gen):
    for record in gen.load_records():
        for h in record["headline"]:
            assert h["reference"], record["_path"]
            if h.get("ratio") is not None and h.get("reference_value") is not None:
                better = h["value"] / h["reference_value"]
                assert h["ratio"] == pytest.approx(better if h["higher_is_better"] else 1 / better, rel=1e-9), \
                    record["_path"]


def test_every_benchmark_script_writes_a_record(repo):
    scripts = sorted((repo / "benchmarks").glob("bench_*.py"))
    assert scripts
    silent = [p.name for p in scripts if "write_record(" not in p.read_text()]
    assert not silent, f"benchmarks without a record: {silent}"


def test_a_record_without_a_required_key_is_refused_with_its_path(gen, tmp_path):
    (tmp_path / "bench_x").mkdir()
    (tmp_path / "bench_x" / "r.json").write_text(json.dumps({"benchmark": "bench_x"}))
    with pytest.raises(SystemExit, match=r"r\.json: benchmark record without 'date'"):
        gen.load_records(tmp_path)
