"""`colcon build` of this package and irld_msgs, and the layout `ros2 run irld_ros estimator` needs.

There is no ros2cli here, so the test does what a user's shell and ``ros2 run`` do: it
sources the install space's ``local_setup.bash``, finds the package prefix through the
ament index, takes ``<prefix>/lib/irld_ros/estimator`` and executes that file itself,
shebang and all (``ros2 run`` execs it), with this project's venv first on PATH (as an
activated venv, or /usr/bin on a ROS machine, puts a python3 that has rclpy there).  The
node must import the *installed* copy, start on a map, publish its capability map over
DDS and shut down cleanly on SIGINT.  colcon lives in its own venv (``.venv-colcon``,
from ``requirements-colcon.txt``; it pins its own pytest) whose Python has no rclpy: the
installed executable must not name that interpreter (setup.cfg ``[build_scripts]``).
irld_msgs sits inside this package's folder, where colcon's crawl (which stops at a
package) does not look: both are named with ``--paths``, as the README says.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import venv
from pathlib import Path

import pytest
from ros_util import Listener, Spinner, wait_for

pytestmark = pytest.mark.slow  # a colcon build in a venv of its own

ROOT = Path(__file__).resolve().parents[2]
COLCON_VENV = ROOT / ".venv-colcon"
REQUIREMENTS = ROOT / "requirements-colcon.txt"


def colcon_executable() -> Path:
    """colcon from ``.venv-colcon``, created or refreshed when requirements-colcon.txt changed."""
    exe = COLCON_VENV / "bin" / "colcon"
    stamp = COLCON_VENV / "installed-requirements.txt"
    if exe.exists() and stamp.exists() and stamp.read_text() == REQUIREMENTS.read_text():
        return exe
    shutil.rmtree(COLCON_VENV, ignore_errors=True)
    venv.EnvBuilder(with_pip=True).create(COLCON_VENV)
    pip = subprocess.run(
        [str(COLCON_VENV / "bin" / "python"), "-m", "pip", "install", "-q", "-r", str(REQUIREMENTS)], capture_output=True, text=True
    )
    assert pip.returncode == 0, pip.stderr[-3000:]
    stamp.write_text(REQUIREMENTS.read_text())
    return exe


@pytest.fixture(scope="module")
def install_space(tmp_path_factory) -> Path:
    """A colcon workspace holding the tracked files of this checkout, built; returns install/."""
    ws = tmp_path_factory.mktemp("colcon_ws")
    src = ws / "src" / "irld_ros"
    files = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True).stdout.decode().split("\0")
    for name in filter(None, files):
        if (ROOT / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    command = [str(colcon_executable()), "build", "--paths", "src/irld_ros", "src/irld_ros/irld_msgs"]
    build = subprocess.run([*command, "--cmake-args", "-DBUILD_TESTING=OFF"], cwd=ws, capture_output=True, text=True)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    return ws / "install"


def test_colcon_installs_the_ros2_run_layout(install_space):
    pkg = install_space / "irld_ros"
    exe = pkg / "lib" / "irld_ros" / "estimator"
    assert exe.is_file() and os.access(exe, os.X_OK), "ros2 run looks for lib/irld_ros/estimator"
    assert (pkg / "share" / "ament_index" / "resource_index" / "packages" / "irld_ros").is_file()
    assert (pkg / "share" / "irld_ros" / "package.xml").is_file()
    assert (pkg / "share" / "irld_ros" / "config" / "estimator.yaml").read_text() == (ROOT / "config" / "estimator.yaml").read_text()
    msgs = install_space / "irld_msgs"
    assert (msgs / "share" / "ament_index" / "resource_index" / "packages" / "irld_msgs").is_file()
    assert (msgs / "share" / "irld_msgs" / "msg" / "PersonModel.msg").read_text() == (
        ROOT / "irld_msgs" / "msg" / "PersonModel.msg"
    ).read_text()
    assert list(msgs.glob("lib/python3*/site-packages/irld_msgs/msg/_person_model.py"))


def test_the_installed_executable_runs_on_the_python3_of_its_environment(install_space):
    first = (install_space / "irld_ros" / "lib" / "irld_ros" / "estimator").read_text().splitlines()[0]
    assert first == "#!/usr/bin/env python3", f"colcon's own interpreter has no rclpy; got {first}"


def test_ros2_run_finds_and_starts_the_installed_node(install_space, tmp_path):
    pkg = install_space / "irld_ros"
    site = next(pkg.glob("lib/python3*/site-packages"))
    env = dict(os.environ, PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ["PATH"]]), PYTHONUNBUFFERED="1")
    env.pop("PYTHONPATH", None)
    lookup = (
        "from ament_index_python.packages import get_package_prefix; import irld_ros, irld_msgs.msg, os; "
        "print(os.path.join(get_package_prefix('irld_ros'), 'lib', 'irld_ros', 'estimator')); print(irld_ros.__file__); "
        "print(irld_msgs.msg.__file__)"
    )
    setup = f"source {install_space / 'local_setup.bash'}"
    found = subprocess.run(
        ["bash", "-c", f'{setup} && python3 -c "{lookup}"'], env=env, cwd=tmp_path, capture_output=True, text=True, check=True
    ).stdout.split()
    assert Path(found[0]) == pkg / "lib" / "irld_ros" / "estimator"
    assert Path(found[1]).is_relative_to(site), f"the node must import the installed copy, got {found[1]}"
    msgs_site = next((install_space / "irld_msgs").glob("lib/python3*/site-packages"))
    assert Path(found[2]).is_relative_to(msgs_site), f"irld_msgs must come from the install space, got {found[2]}"

    ns = f"/colcon_{os.getpid()}"
    log = tmp_path / "node.log"
    args = f"--ros-args -p map_file:=designed -p state_dir:={tmp_path / 'state'} -r __ns:={ns}"
    # `ros2 run irld_ros estimator ...` = exec of the file: its shebang picks the interpreter
    proc = subprocess.Popen(
        ["bash", "-c", f"{setup} && exec {found[0]} {args}"], env=env, cwd=tmp_path, stdout=log.open("w"), stderr=subprocess.STDOUT
    )
    spinner = Spinner()
    try:
        listener = Listener(spinner.node("colcon_probe"), f"{ns}/estimator")
        wait_for(lambda: listener.capability or proc.poll() is not None, 30, f"{ns}/estimator/capability_map from the installed node")
        assert proc.poll() is None, log.read_text()
        assert listener.capability[-1].info.width == 7
        wait_for(lambda: listener.person_model, 10, f"{ns}/estimator/person_model (irld_msgs from the install space)")
        assert listener.person_model[-1].sequence == -1 and list(listener.person_model[-1].tile_types) == ["land", "pit"]
    finally:
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=20)
        spinner.close()
    text = log.read_text()
    assert rc == 0 and "Traceback" not in text, text
    assert "map 'designed'" in text
