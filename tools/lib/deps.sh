# Shared by tools/demo, tools/test and tools/bench: installs what the project
# needs on a Debian machine, only when it is missing.
# shellcheck shell=bash

# System packages the build and the tests need.
GAITRIG_APT_BUILD=(pkg-config libturbojpeg0-dev libjpeg62-turbo-dev clang libclang-dev libfontconfig1-dev libfreetype-dev libopencv-dev fonts-dejavu-core)
GAITRIG_APT_TEST=(python3 python3-pip v4l-utils systemd util-linux passwd chromium chromium-driver)
# What the benchmarks compare against: CloudCompare (C2C), GStreamer's
# cameraundistort, and (Python) Open3D for ICP and Poisson.
GAITRIG_APT_BENCH=(cloudcompare gstreamer1.0-tools gstreamer1.0-plugins-base gstreamer1.0-plugins-good gstreamer1.0-opencv)
GAITRIG_PIP_BENCH=(open3d)
# Python packages the tests use as independent readers of our files.
GAITRIG_PIP_TEST=(mcap mcap-protobuf-support protobuf pillow ezc3d opencv-python-headless)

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
