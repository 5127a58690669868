"""A user's ``git clone`` has nothing beside it: the tests read only what the repository holds."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OUTSIDE = re.compile(r"\.\./shared|[\"']shared[\"']|parents\[\d\] / [\"']shared")
"""A path into a ``shared/`` folder beside the repository, as code would write it."""


def tracked_files() -> list[str]:
    """The repository's tracked files (skips the test outside a git checkout)."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    done = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True)
    return done.stdout.split()


def test_no_code_test_or_script_reads_a_folder_beside_the_repository():
    this = Path(__file__).relative_to(ROOT).as_posix()
    code = [f for f in tracked_files() if f.endswith((".py", ".sh", ".cfg", ".toml")) or f.startswith((".ci/", "scripts/", "bin/"))]
    found = [
        f"{f}:{n}"
        for f in code
        if f != this
        for n, line in enumerate((ROOT / f).read_text().splitlines(), 1)
        if OUTSIDE.search(line) and not re.search(r"assert .* not in ", line)  # a check that docs do not point there
    ]
    assert not found, f"these lines read a shared/ folder beside the repository, which a user's clone has none of: {found}"


def fixture_tests(root: Path) -> list[str]:
    """The test files that read ``test/fixtures`` and need no DDS."""
    return sorted(
        p.relative_to(root).as_posix()
        for p in (root / "test").rglob("test_*.py")
        if '"fixtures" / ' in p.read_text() and p.parent.name != "ros" and p.name != Path(__file__).name
    )


@pytest.mark.slow
def test_the_fixture_tests_pass_in_a_fresh_clone_with_nothing_beside_it(tmp_path):
    tracked_files()
    clone = tmp_path / "alone" / "irld_ros"
    subprocess.run(["git", "clone", "--quiet", str(ROOT), str(clone)], check=True, timeout=120)
    assert list(clone.parent.iterdir()) == [clone]  # nothing beside the clone
    tests = fixture_tests(clone)
    assert len(tests) >= 5, f"expected the nav2 / rosbag2 fixture tests in the clone, found {tests}"
    env = {**os.environ, "PYTHONPATH": str(clone)}  # the clone's irld_ros before the editable install's
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests],
        cwd=clone,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, f"fixture tests failed in a clone with nothing beside it:\n{done.stdout[-4000:]}\n{done.stderr[-2000:]}"
    assert re.search(r"\d+ passed", done.stdout)
    imported = subprocess.run(
        [sys.executable, "-c", "import irld_ros; print(irld_ros.__file__)"], cwd=clone, env=env, capture_output=True, text=True, check=True
    )
    assert Path(imported.stdout.strip()).is_relative_to(clone), (
        f"the clone's tests imported {imported.stdout.strip()}, not the clone's package"
    )
