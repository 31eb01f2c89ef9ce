#!/usr/bin/env bash
# One idempotent setup for destruction_sim on a fresh Debian machine with Python 3.11:
#   1. Debian packages (apt-get, as root) that the build and tests need
#   2. .venv with the pinned Python dependencies (requirements.txt + constraints.txt)
#   3. rewrite the ROS wheels' CMake export files, which name their build machine's
#      Python include dirs, to this venv's (inside .venv only)
#   4. colcon build of msg_defs (destruction_sim_msgs) and the package into install/
#   5. compile the numba kernels into their on-disk cache (dsim warm, ~3 min the first
#      time): otherwise the first node or test to start pays it, and nodes started
#      together each compile the same kernels
# A second run with nothing changed only checks stamps (a few seconds) and changes nothing.
# Options: --update-lock  re-resolve requirements.txt and rewrite constraints.txt
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
STEP="start"
fail() { echo "setup.sh: FAILED at step '$STEP': $1" >&2; echo "setup.sh: fix: $2" >&2; exit 1; }
trap 'rc=$?; [ $rc -ne 0 ] && [ "$STEP" != done ] && echo "setup.sh: step \"$STEP\" exited with status $rc (see the output above)" >&2' EXIT
say() { echo "setup.sh: $*"; }
UPDATE_LOCK=0
for a in "$@"; do case "$a" in --update-lock) UPDATE_LOCK=1 ;; *) fail "unknown option $a" "run ./setup.sh [--update-lock]";; esac; done

hash_of() { { for f in "$@"; do [ -f "$f" ] && { echo "$f"; cat "$f"; }; done; true; } | sha256sum | cut -d' ' -f1; }

# ---------------------------------------------------------------- 1. Debian packages
STEP="debian packages"
# cmake/g++: rosidl C/C++ typesupport; iproute2/util-linux: private network namespaces
# for tests; libegl1/libgl1-mesa-dri: headless OpenGL (llvmpipe) for rendering; ffmpeg: video.
DEB_PKGS=(cmake g++ make iproute2 util-linux libegl1 libgl1-mesa-dri ffmpeg)
missing=()
for p in "${DEB_PKGS[@]}"; do dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  say "installing Debian packages: ${missing[*]}"
  [ "$(id -u)" = 0 ] || fail "Debian packages missing: ${missing[*]}" "run as root, or: sudo apt-get install -y ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq || fail "apt-get update failed" "check that the Debian registry is reachable"
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null || fail "apt-get install ${missing[*]} failed" "run it by hand to see why"
fi

# ---------------------------------------------------------------- 2. venv
STEP="python venv"
PY="${PYTHON:-python3.11}"
command -v "$PY" >/dev/null || fail "$PY not found" "install Python 3.11 or set PYTHON=/path/to/python3.11"
"$PY" -c 'import sys; assert sys.version_info[:2] == (3, 11)' || fail "$PY is not Python 3.11" "set PYTHON=/path/to/python3.11 (the ROS Jazzy wheels are cp311)"
if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV"
  "$PY" -m venv "$VENV" || fail "python -m venv failed" "install the venv module (Debian: python3.11-venv)"
fi
STEP="pip install"
REQ_HASH="$(hash_of requirements.txt constraints.txt)"
mkdir -p log
if [ "$UPDATE_LOCK" = 1 ]; then
  say "re-resolving requirements.txt (constraints.txt will be rewritten)"
  "$VENV/bin/pip" install -q --disable-pip-version-check -r requirements.txt > log/pip-install.txt 2>&1 || { grep -v '^WARNING: Location' log/pip-install.txt; fail "pip install failed" "read pip's message above"; }
  "$VENV/bin/pip" freeze --disable-pip-version-check 2>/dev/null | grep -v '^WARNING' | grep -v -E '^(destruction[-_]sim|-e )' > constraints.txt
  REQ_HASH="$(hash_of requirements.txt constraints.txt)"
  echo "$REQ_HASH" > "$VENV/.ds_requirements"
elif [ "$(cat "$VENV/.ds_requirements" 2>/dev/null)" != "$REQ_HASH" ]; then
  say "installing pinned Python packages (requirements.txt, constraints.txt)"
  mkdir -p log
  rc=0; "$VENV/bin/pip" install -q --disable-pip-version-check -r requirements.txt -c constraints.txt > log/pip-install.txt 2>&1 || rc=$?
  grep -v '^WARNING: Location' log/pip-install.txt || true
  [ "$rc" = 0 ] || fail "pip install exited with $rc" "read pip's message above; a pin in constraints.txt may be unavailable: ./setup.sh --update-lock"
  echo "$REQ_HASH" > "$VENV/.ds_requirements"
fi

# ---------------------------------------------------------------- 3. CMake export paths
STEP="rewrite wheel cmake paths"
PYINC="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
NPINC="$("$VENV/bin/python" -c 'import numpy; print(numpy.get_include())')"
[ -f "$PYINC/Python.h" ] || fail "no Python.h in $PYINC" "install the Python 3.11 headers (Debian: python3.11-dev)"
mapfile -t stale < <(grep -rlI --include='*.cmake' '/opt/python/cp311-cp311' "$VENV/share" 2>/dev/null || true)
if [ ${#stale[@]} -gt 0 ]; then
  say "rewriting build-machine paths in ${#stale[@]} CMake export files"
  sed -i -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$NPINC#g" \
         -e "s#/opt/python/cp311-cp311/include/python3.11#$PYINC#g" "${stale[@]}"
fi

# ---------------------------------------------------------------- 4. colcon build
STEP="colcon build"
mkdir -p log
BUILD_HASH="$(hash_of tools/vendor/tf2_msgs/msg/TFMessage.msg tools/vendor/tf2_msgs/CMakeLists.txt msg_defs/CMakeLists.txt msg_defs/package.xml msg_defs/msg/* msg_defs/srv/* package.xml setup.py setup.cfg resource/destruction_sim config/*.yaml)$REQ_HASH"
if [ "$(cat install/.ds_build 2>/dev/null)" != "$BUILD_HASH" ] || [ ! -d install/destruction_sim_msgs ] || [ ! -d install/destruction_sim ]; then
  say "colcon build (destruction_sim_msgs, destruction_sim) into install/"
  export PATH="$VENV/bin:$PATH" CMAKE_PREFIX_PATH="$VENV" AMENT_PREFIX_PATH="$VENV" _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
  export LD_LIBRARY_PATH="$VENV/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
  # tf2_msgs (for /tf_static) has no PyPI wheel: build a TFMessage-only copy where it is missing
  PATHS=(msg_defs .)
  if ! "$VENV/bin/python" -c 'import tf2_msgs' 2>/dev/null; then
    rm -rf build/vendor_src && mkdir -p build/vendor_src && cp -r tools/vendor/tf2_msgs build/vendor_src/
    rm -f build/vendor_src/tf2_msgs/COLCON_IGNORE
    PATHS=(build/vendor_src/tf2_msgs "${PATHS[@]}")
  fi
  "$VENV/bin/colcon" --log-base log build --paths "${PATHS[@]}" --build-base build --install-base install \
      --symlink-install --event-handlers console_cohesion- status- summary+ \
      --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF \
      > log/colcon-build.txt 2>&1 || { tail -40 log/colcon-build.txt >&2; fail "colcon build failed (full log: log/colcon-build.txt)" "read the CMake/setuptools error above"; }
  echo "$BUILD_HASH" > install/.ds_build
fi
# ---------------------------------------------------------------- 5. numba kernel cache
STEP="numba kernel cache"
WARM_HASH="$(hash_of $(find destruction_sim -name '*.py' | LC_ALL=C sort) config/fragile_wall_ball.yaml)$REQ_HASH"
if [ "$(cat install/.ds_warm 2>/dev/null)" != "$WARM_HASH" ] \
    || ! ls destruction_sim/core/edem/__pycache__/driver.run_substeps-*.nbi >/dev/null 2>&1; then
  say "compiling the numba kernels into their cache (dsim warm; about 3 minutes the first time)"
  ( . tools/env.sh && exec python -m destruction_sim.cli.warm ) > log/warm.txt 2>&1 || { tail -20 log/warm.txt >&2; fail "dsim warm failed (full log: log/warm.txt)" "run python -m destruction_sim.cli.warm to see why"; }
  echo "$WARM_HASH" > install/.ds_warm
fi
STEP="done"
say "ready. Run with ./dsim (e.g. ./dsim run, ./dsim test)."
