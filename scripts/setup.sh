#!/usr/bin/env bash
# Create or reuse .venv, install the pinned requirements and irld_ros itself into it, and
# build the interface package irld_msgs into the venv prefix (each step idempotent: skipped
# when its inputs did not change). scripts/env.sh runs it, then activates.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3.11}"
command -v "$PY" >/dev/null 2>&1 || PY=python3
if [ ! -x .venv/bin/python ]; then
  echo "[irld_ros] creating .venv with $PY"
  "$PY" -m venv .venv
fi
# One set-up at a time per venv (shells that source env.sh at once wait here, then find it done)
if command -v flock >/dev/null 2>&1; then
  exec 9>.venv/.setup.lock
  flock 9
fi
STAMP=.venv/.irld_ros_installed
WANT="$(cat requirements.txt setup.py setup.cfg | sha256sum | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
  echo "[irld_ros] installing pinned requirements into .venv"
  .venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
  .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e . 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
  echo "$WANT" > "$STAMP"
fi
# An editable install skips setup.py's data_files; mirror the ament layout into the
# venv prefix so ament_index finds the package and `lib/irld_ros/estimator` exists.
install -D -m 755 bin/estimator .venv/lib/irld_ros/estimator
install -D -m 644 resource/irld_ros .venv/share/ament_index/resource_index/packages/irld_ros
install -D -m 644 package.xml .venv/share/irld_ros/package.xml
for f in config/*.yaml launch/*.launch.* launch/rviz/*.rviz maps/*.yaml maps/*.pgm maps/README.md; do
  if [ -e "$f" ]; then install -D -m 644 "$f" ".venv/share/irld_ros/$f"; fi
done
# irld_msgs (ament_cmake, rosidl) into the venv prefix, as colcon would install it (the C and
# Python interfaces, which rclpy uses: IRLD_MSGS_PYTHON_ONLY skips the C++ ones); rebuilt
# when its files or the pinned ROS packages (the generators, the messages it uses) change.
MSGS_STAMP=.venv/.irld_msgs_installed
MSGS_WANT="$( (grep -E '^(ros-|catkin-pkg)' requirements.txt; find irld_msgs -type f -print0 | LC_ALL=C sort -z | xargs -0 cat) | sha256sum | cut -d' ' -f1)"
if [ ! -f "$MSGS_STAMP" ] || [ "$(cat "$MSGS_STAMP")" != "$MSGS_WANT" ]; then
  command -v cmake >/dev/null 2>&1 || { echo "[irld_ros] building irld_msgs needs cmake and a C/C++ compiler (apt-get install cmake g++)" >&2; exit 1; }
  echo "[irld_ros] building irld_msgs into .venv"
  VENV="$PWD/.venv"
  BUILD="$VENV/build/irld_msgs"
  rm -rf "$BUILD" && mkdir -p "$BUILD"
  if ! (
    export PATH="$VENV/bin:$PATH" AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV"
    cmake -S irld_msgs -B "$BUILD" -DIRLD_MSGS_PYTHON_ONLY=ON -DCMAKE_INSTALL_PREFIX="$VENV" -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF \
      && cmake --build "$BUILD" --parallel "$(nproc 2>/dev/null || echo 2)" && cmake --install "$BUILD"
  ) >"$BUILD.log" 2>&1; then
    tail -n 40 "$BUILD.log" >&2
    echo "[irld_ros] building irld_msgs failed (log: $BUILD.log)" >&2
    exit 1
  fi
  echo "$MSGS_WANT" > "$MSGS_STAMP"
fi
[ "$(stat -c %Y.%s irld_ros/core/kernels.py)" = "$(cat .venv/.irld_ros_kernels 2>/dev/null)" ] || { .venv/bin/python -m irld_ros.core.kernels --warm && stat -c %Y.%s irld_ros/core/kernels.py > .venv/.irld_ros_kernels; } || echo "[irld_ros] warming the numba kernels failed: fits compile them on first use" >&2
