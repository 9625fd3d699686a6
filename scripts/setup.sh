#!/usr/bin/env bash
# One-time set-up for a fresh machine of this project's kind (Debian 12, Rust toolchain present).
# Installs only what is missing, so a second run takes well under a second.
# Source it (`. scripts/setup.sh`) to get ORT_DYLIB_PATH exported into the calling shell.
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cache_dir="$repo_root/.cache"
mkdir -p "$cache_dir"

# --- Debian packages: fonts and fontconfig for the plots (plotters' ttf backend), Chromium for
#     the ground station page's browser tests (ground/tests/browser.rs), GStreamer for the
#     camera's `gstreamer` source (headers to build gstreamer-rs; base and good plug-ins for
#     videotestsrc, filesrc, decodebin, jpegdec and v4l2src; gst-launch for trying a pipeline) ---
need_debs=()
for pkg in pkg-config libfontconfig1-dev fonts-dejavu-core chromium \
  libgstreamer1.0-dev libgstreamer-plugins-base1.0-dev gstreamer1.0-plugins-base \
  gstreamer1.0-plugins-good gstreamer1.0-tools; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need_debs+=("$pkg")
done
if ((${#need_debs[@]})); then
  echo "setup: installing Debian packages: ${need_debs[*]}" >&2
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_debs[@]}" >/dev/null
fi

# --- ONNX Runtime shared library, from the pinned PyPI wheel (no pip install needed) ---
ort_version="1.31.1"
ort_dir="$cache_dir/onnxruntime-$ort_version"
ort_lib="$ort_dir/onnxruntime/capi/libonnxruntime.so.$ort_version"
if [[ ! -f "$ort_lib" ]]; then
  echo "setup: fetching onnxruntime $ort_version wheel from PyPI" >&2
  mkdir -p "$ort_dir"
  python3 -m pip download --quiet --no-deps "onnxruntime==$ort_version" -d "$ort_dir"
  unzip -q -o "$ort_dir"/onnxruntime-"$ort_version"-*.whl 'onnxruntime/capi/libonnxruntime*' -d "$ort_dir"
fi
export ORT_DYLIB_PATH="$ort_lib"

# --- MAVSDK's Python wheel: its server plug-ins play the autopilot in the autopilot stage's
#     tests (tests/harness/mavlink_vehicle.py); nothing at run time needs it ---
mavsdk_version="4.1.0"
if ! python3 -c "import mavsdk, sys; sys.exit(mavsdk.__version__ != '$mavsdk_version')" 2>/dev/null; then
  echo "setup: installing mavsdk $mavsdk_version from PyPI" >&2
  python3 -m pip install --quiet --root-user-action=ignore "mavsdk==$mavsdk_version"
fi
