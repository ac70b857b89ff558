#!/usr/bin/env bash
# Build tf2_msgs (TFMessage, TF2Error) from tools/tf2_msgs/msg and install it into a virtualenv,
# as colcon would install an ament_cmake interface package into a prefix.
#   usage: tools/tf2_msgs/build.sh VENV [BUILD_DIR]
# Skipped when `import tf2_msgs.msg` already works (a sourced ROS install has the system package).
set -euo pipefail
venv=$(cd "$1" && pwd)
here=$(cd "$(dirname "$0")" && pwd)
build=${2:-$here/../../build/tf2_msgs}
py=$venv/bin/python
if "$py" -c "import tf2_msgs.msg" 2>/dev/null; then
  echo "tf2_msgs: already importable ($("$py" -c 'import tf2_msgs, os; print(os.path.dirname(tf2_msgs.__file__))')), not built"
  exit 0
fi
for tool in cmake make cc c++; do
  command -v "$tool" >/dev/null || { echo "tf2_msgs: error: '$tool' is needed to build tf2_msgs" >&2; exit 1; }
done
start=$(date +%s)
"$py" -m pip install --quiet -r "$here/build-requirements.txt"
rm -rf "$build" && mkdir -p "$build"
export AMENT_PREFIX_PATH=$venv CMAKE_PREFIX_PATH=$venv PATH=$venv/bin:$PATH
if ! (cd "$build" && cmake "$here" -DCMAKE_INSTALL_PREFIX="$venv" -DPython3_EXECUTABLE="$py" \
        -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release >cmake.log 2>&1 \
      && make -j"$(nproc)" >make.log 2>&1 && make install >install.log 2>&1); then
  echo "tf2_msgs: error: build failed; see $build/*.log" >&2
  tail -20 "$build"/*.log >&2
  exit 1
fi
"$py" -c "from tf2_msgs.msg import TFMessage" || { echo "tf2_msgs: error: built but not importable" >&2; exit 1; }
echo "tf2_msgs: built and installed into $venv in $(( $(date +%s) - start )) s"
