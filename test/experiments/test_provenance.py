"""Every study's results.json names the code that made it (irld_ros.experiments.provenance)."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from irld_ros.experiments.provenance import PACKAGE_ROOT, code_stamp, source_digest


def _tree(tmp_path):
    root = tmp_path / "pkg"
    (root / "core").mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "core" / "fit.py").write_text("def fit():\n    return 1\n")
    return root


def test_the_digest_follows_the_source_and_nothing_else(tmp_path):
    root = _tree(tmp_path)
    before = source_digest(root)
    (root / "core" / "__pycache__").mkdir()
    (root / "core" / "__pycache__" / "fit.cpython-311.pyc").write_bytes(b"\x00cache")
    (root / "core" / "notes.txt").write_text("not code")
    assert source_digest(root) == before
    (root / "core" / "fit.py").write_text("def fit():\n    return 2\n")
    assert source_digest(root) != before
    (root / "core" / "fit.py").write_text("def fit():\n    return 1\n")
    assert source_digest(root) == before
    (root / "core" / "fit.py").rename(root / "fit.py")  # the same bytes elsewhere are other code
    assert source_digest(root) != before


@pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")
def test_the_stamp_names_the_commit_and_whether_the_files_differ_from_it(tmp_path):
    root = _tree(tmp_path)
    assert code_stamp(root)["commit"] is None and code_stamp(root)["modified"] is None  # not a checkout
    git = ["git", "-C", str(root), "-c", "user.name=t", "-c", "user.email=t@example.org"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "c"], check=True)
    head = subprocess.run([*git, "rev-parse", "HEAD"], check=True, capture_output=True, text=True).stdout.strip()
    stamp = code_stamp(root)
    assert stamp["commit"] == head and stamp["modified"] is False
    assert stamp["source_sha256"] == source_digest(root) and stamp["numpy"]
    (root / "core" / "fit.py").write_text("def fit():\n    return 3\n")
    assert code_stamp(root)["modified"] is True


def test_the_installed_package_is_what_is_stamped():
    assert (PACKAGE_ROOT / "experiments" / "provenance.py").is_file()
    assert code_stamp()["source_sha256"] == source_digest()
