# Shared by tools/demo, tools/test and tools/bench: installs what the project
# needs on a Debian machine, only when it is missing.
# shellcheck shell=bash

# System packages the build and the tests need.
GAITRIG_APT_BUILD=(pkg-config libturbojpeg0-dev libjpeg62-turbo-dev clang libclang-dev libfontconfig1-dev libfreetype-dev libopencv-dev fonts-dejavu-core)
GAITRIG_APT_TEST=(python3 python3-pip python3-venv v4l-utils systemd util-linux passwd slurmctld slurmd slurm-client munge chromium chromium-driver ffmpeg)
# What the benchmarks compare against: CloudCompare (C2C), GStreamer's
# cameraundistort, and (Python) Open3D for ICP and Poisson.
GAITRIG_APT_BENCH=(cloudcompare gstreamer1.0-tools gstreamer1.0-plugins-base gstreamer1.0-plugins-good gstreamer1.0-opencv)
GAITRIG_PIP_BENCH=(open3d)
# Python packages the tests use as independent readers of our files.
GAITRIG_PIP_TEST=(mcap mcap-protobuf-support protobuf pillow ezc3d opencv-python-headless pandas)

gaitrig_sudo() {
  if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi
}

gaitrig_apt() {
  local missing=()
  local p
  for p in "$@"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    echo "installing Debian packages: ${missing[*]}"
    gaitrig_sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive gaitrig_sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  fi
}

gaitrig_pip() {
  [ $# -gt 0 ] || return 0
  local missing=()
  local p
  for p in "$@"; do
    python3 -m pip show -q "${p%%[=<>]*}" >/dev/null 2>&1 || missing+=("$p")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    echo "installing Python packages: ${missing[*]}"
    python3 -m pip install -q --disable-pip-version-check "${missing[@]}" 2>/dev/null \
      || python3 -m pip install -q --disable-pip-version-check --break-system-packages "${missing[@]}"
  fi
}

gaitrig_rust() {
  if ! command -v cargo >/dev/null 2>&1; then
    [ -x "$HOME/.cargo/bin/cargo" ] || {
      echo "installing the Rust toolchain with rustup"
      gaitrig_apt curl ca-certificates
      curl -sSf https://sh.rustup.rs | sh -s -- -y --profile minimal
    }
    export PATH="$HOME/.cargo/bin:$PATH"
  fi
}

gaitrig_nextest() {
  command -v cargo-nextest >/dev/null 2>&1 || cargo install --locked cargo-nextest
}

# BlazePose (2D pose, gaitrig_pose::blazepose): mediapipe 0.10.14, whose
# wheel ships the models, in its own venv (it needs numpy<2 and protobuf 4,
# and its opencv-contrib-python would share cv2/ with the interpreter's
# opencv-python-headless). Readable by every user, the service user too.
GAITRIG_POSE_VENV="${GAITRIG_POSE_VENV:-/opt/gaitrig/pose-venv}"
GAITRIG_POSE_PIP=("mediapipe==0.10.14" "numpy<2")

# The venv works: mediapipe 0.10.14 imports and both models are in the wheel.
gaitrig_pose_ok() {
  "$GAITRIG_POSE_VENV/bin/python3" -I -c '
import os, mediapipe, cv2, numpy
assert mediapipe.__version__ == "0.10.14", mediapipe.__version__
root = os.path.dirname(os.path.dirname(mediapipe.__file__))
for m in ("pose_detection/pose_detection.tflite", "pose_landmark/pose_landmark_full.tflite"):
    assert os.path.isfile(os.path.join(root, "mediapipe/modules", m)), m
' >/dev/null 2>&1
}

gaitrig_pose_venv() {
  gaitrig_pose_ok && return 0
  local py="" c
  # mediapipe 0.10.14 has wheels for CPython 3.8-3.12. A venv runs its base
  # interpreter, so prefer the system's (a user's pyenv is not readable by
  # the service user).
  for c in /usr/bin/python3.12 /usr/bin/python3.11 /usr/bin/python3.10 /usr/bin/python3.9 /usr/bin/python3.8 \
           python3.12 python3.11 python3.10 python3.9 python3.8 python3; do
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(not ((3, 8) <= sys.version_info[:2] <= (3, 12)))' 2>/dev/null; then
      py="$(command -v "$c")"; break
    fi
  done
  if [ -z "$py" ]; then
    gaitrig_apt python3 python3-venv
    py="$(command -v python3)"
  fi
  "$py" -c 'import venv, ensurepip' 2>/dev/null || gaitrig_apt python3-venv
  echo "installing BlazePose (mediapipe 0.10.14, about 1.1 GB) into $GAITRIG_POSE_VENV with $py"
  gaitrig_sudo mkdir -p "$(dirname "$GAITRIG_POSE_VENV")"
  if [ -e "$GAITRIG_POSE_VENV" ]; then
    [ -f "$GAITRIG_POSE_VENV/pyvenv.cfg" ] || { echo "$GAITRIG_POSE_VENV exists and is not a venv: not touching it" >&2; return 1; }
    gaitrig_sudo rm -rf "$GAITRIG_POSE_VENV"
  fi
  gaitrig_sudo "$py" -m venv "$GAITRIG_POSE_VENV"
  gaitrig_sudo "$GAITRIG_POSE_VENV/bin/python3" -m pip install -q --disable-pip-version-check --no-input "${GAITRIG_POSE_PIP[@]}"
  gaitrig_sudo chmod -R a+rX "$GAITRIG_POSE_VENV"
  gaitrig_pose_ok || { echo "BlazePose venv $GAITRIG_POSE_VENV does not work after installing" >&2; return 1; }
}

# The trial in 3D (tests/viz.rs): Debian's Blender (its glTF importer needs
# numpy), Chromium, and Node.js (18 or newer) with tools/viewer's test
# packages, the Khronos glTF validator and playwright-core (npm ci
# --omit=dev, 9 MB; three.js and esbuild, for rebuilding dist/viewer.js, are
# devDependencies and not installed here).
GAITRIG_APT_VIZ=(blender python3-numpy chromium)

gaitrig_viz() {
  gaitrig_apt "${GAITRIG_APT_VIZ[@]}"
  command -v node >/dev/null 2>&1 || gaitrig_apt nodejs
  command -v npm >/dev/null 2>&1 || gaitrig_apt npm
  if ! (cd tools/viewer && npm ls --omit=dev >/dev/null 2>&1); then
    echo "installing tools/viewer's npm packages: gltf-validator playwright-core"
    (cd tools/viewer && npm ci --omit=dev --ignore-scripts --no-audit --no-fund --loglevel=error)
  fi
}
