"""The set-up scripts: sourcing scripts/env.sh leaves the caller's shell as it was."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SHELL_STATE = 'printf "%s|%s|%s\\n" "$-" "$(set -o | grep -E "^(errexit|nounset|pipefail)" | tr -s " \\t" ":" | tr "\\n" ",")" "$PWD"'
"""One line: the single-letter options, errexit / nounset / pipefail on or off, the working directory."""


def run_interactive(script: str, cwd: Path) -> subprocess.CompletedProcess:
    """``script`` in an interactive bash (``bash -i``: ``$-`` holds ``i`` as a user's terminal does)."""
    bash = shutil.which("bash")
    if bash is None:
        pytest.skip("no bash on this machine")
    return subprocess.run([bash, "--norc", "-i", "-c", script], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_sourcing_env_sh_keeps_the_callers_options_and_directory(tmp_path):
    script = f'{SHELL_STATE}; source {ROOT / "scripts" / "env.sh"} >/dev/null; {SHELL_STATE}; ls /nonexistent-dir 2>/dev/null; echo still-here; [ -n "$VIRTUAL_ENV" ] && echo activated'
    done = run_interactive(script, tmp_path)
    lines = done.stdout.splitlines()
    assert len(lines) >= 4, f"the shell ended early: stdout {done.stdout!r}, stderr {done.stderr[-2000:]!r}"
    before, after = lines[0], lines[1]
    assert "i" in before.split("|")[0], f"not an interactive shell: {before!r}"
    assert after == before, f"sourcing scripts/env.sh changed the shell: before {before!r}, after {after!r}"
    assert "errexit:off" in after and "pipefail:off" in after and "nounset:off" in after
    assert lines[2:4] == ["still-here", "activated"], f"a failing command ended the shell after sourcing: {lines!r}"


def test_a_failed_set_up_returns_instead_of_closing_the_shell(tmp_path):
    copy = tmp_path / "repo"
    (copy / "scripts").mkdir(parents=True)
    for name in ("env.sh", "setup.sh"):
        shutil.copy(ROOT / "scripts" / name, copy / "scripts" / name)
    (copy / ".venv" / "bin").mkdir(parents=True)
    (copy / ".venv" / "bin" / "python").write_text("#!/bin/sh\nexit 1\n")
    (copy / ".venv" / "bin" / "python").chmod(0o755)  # a venv whose python fails: the install step fails
    done = run_interactive(f"source scripts/env.sh; echo rc=$?; {SHELL_STATE}", copy)
    assert "rc=1" in done.stdout, f"stdout {done.stdout!r}, stderr {done.stderr[-2000:]!r}"
    assert "set-up failed" in done.stderr
    assert "errexit:off" in done.stdout.splitlines()[-1]
