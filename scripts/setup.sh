#!/usr/bin/env bash
# Installs the system packages teletwin needs on Debian 12, and nothing when all are there.
# Run as root (or with sudo available). Every issue that needs a package adds it here.
set -euo pipefail

packages=(
  # Building: C toolchain, clang for bindgen, pkg-config.
  build-essential clang libclang-dev pkg-config
  # Video source and VR view: OpenCV.
  libopencv-dev
  # HEVC through FFmpeg (libx265 inside libavcodec), and ffprobe for tests.
  libavcodec-dev libavformat-dev libavutil-dev libswscale-dev libswresample-dev libavdevice-dev libavfilter-dev
  ffmpeg
  # Offscreen rendering on Mesa's software Vulkan (lavapipe) or GL (llvmpipe).
  mesa-vulkan-drivers libvulkan1 libegl1 libegl-mesa0 libgl1-mesa-dri
  # Headless browser for the VR page test.
  chromium
  # Font for plot labels.
  fonts-dejavu-core
  # The reference-vector script's virtual environment.
  python3-venv
  # Gamepads as input (gilrs finds them through libudev).
  libudev-dev
  # The trial sweep on a Slurm cluster, and the one-node cluster its test starts.
  slurmctld slurmd slurm-client munge
)

missing=()
for p in "${packages[@]}"; do
  if [ "$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null)" != "install ok installed" ]; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}"
  if [ "$(id -u)" -eq 0 ]; then
    sudo=()
  elif command -v sudo >/dev/null 2>&1; then
    sudo=(sudo)
  else
    echo "setup: missing packages (${missing[*]}) and not root: run this script as root" >&2
    exit 1
  fi
  export DEBIAN_FRONTEND=noninteractive
  "${sudo[@]}" apt-get update -qq
  "${sudo[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "setup: cargo not found: install the Rust toolchain (rustup, Rust >= 1.85)" >&2
  exit 1
fi
