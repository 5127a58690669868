"""The measured tables of docs/ match the stored results JSON they are generated from."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from irld_ros.experiments.results_md import TABLES, block, main

ROOT = Path(__file__).resolve().parents[2]
SOURCES = ("docs/results", "docs/neural_results", "benchmarks/results/node.json", "benchmarks/bench_bags.json", "bags")


@pytest.fixture
def repo_copy(tmp_path):
    """The generated markdown files and the JSON they are made from, copied under tmp_path."""
    for rel in SOURCES + tuple(sorted({t.path for t in TABLES.values()})):
        src, dst = ROOT / rel, tmp_path / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        (shutil.copytree if src.is_dir() else shutil.copy)(src, dst)
    return tmp_path


def test_docs_tables_match_the_stored_results(capsys):
    assert main(["--root", str(ROOT)]) == 0, capsys.readouterr().err


def test_every_table_has_its_markers_in_its_file():
    for name, table in TABLES.items():
        assert block(name).search((ROOT / table.path).read_text()), f"{table.path} has no block for {name}"


@pytest.mark.slow
def test_a_changed_result_makes_the_table_stale_until_rewritten(repo_copy, capsys):
    path = repo_copy / "docs/results/tabular_designed.json"
    results = json.loads(path.read_text())
    results["summary"]["ed"]["dynamics_error"]["unobserved"] = 0.123456
    path.write_text(json.dumps(results))
    assert main(["--root", str(repo_copy)]) == 1
    assert "out of date: docs/results.md" in capsys.readouterr().err
    assert main(["--root", str(repo_copy), "--write"]) == 0
    observed = results["summary"]["ed"]["dynamics_error"]["observed"]
    assert f"| ed | {observed:.3f} | 0.123 |" in (repo_copy / "docs/results.md").read_text()
    assert main(["--root", str(repo_copy)]) == 0


def test_a_missing_block_is_one_sentence_and_exit_2(repo_copy, capsys):
    doc = repo_copy / "docs/node.md"
    doc.write_text(block("node-latency").sub("", doc.read_text()))
    assert main(["--root", str(repo_copy)]) == 2
    err = capsys.readouterr().err
    assert "docs/node.md: no <!-- results:node-latency -->" in err and "Traceback" not in err
