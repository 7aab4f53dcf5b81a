#!/usr/bin/env bash
# Installs what EndoLIFT Twin needs on a fresh Debian/Ubuntu machine: the system
# libraries open3d and PyBullet's EGL renderer load (via apt, as root or with sudo),
# then the Python packages (torch from the CPU build, the project in editable mode).
# --test adds what the tests need: pytest, Xvfb + xdotool for the window tests, Chromium for the
# HTML report.
set -euo pipefail
cd "$(dirname "$0")/.."
test_extra=0
case "${1:-}" in
  "") ;;
  --test) test_extra=1 ;;
  *) echo "setup: unknown option ${1} (the only one is --test)" >&2; exit 2 ;;
esac

missing=()
have_lib() { ldconfig -p | grep -q "$1"; }
have_lib 'libusb-1.0.so.0' || missing+=(libusb-1.0-0)      # open3d
have_lib 'libgomp.so.1' || missing+=(libgomp1)             # open3d
have_lib 'libEGL.so.1' || missing+=(libegl1)               # PyBullet EGL renderer
have_lib 'libEGL_mesa.so.0' || missing+=(libegl-mesa0 libgl1-mesa-dri)   # Mesa llvmpipe (CPU OpenGL)
have_lib 'libGL.so.1' || missing+=(libgl1)
if ((test_extra)); then
  command -v Xvfb >/dev/null || missing+=(xvfb)             # a real X display for the window tests
  command -v xdotool >/dev/null || missing+=(xdotool)       # key presses sent as X events
  command -v chromium >/dev/null || missing+=(chromium)     # the compare report in a real browser
fi
if ((${#missing[@]})); then
  sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
  echo "setup: installing system packages: ${missing[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
# torch first and pinned: this version's CPU wheel lies on the machines' disk; an
# unpinned torch would pull a multi-GB CUDA build.
"$PY" -c 'import torch, sys; sys.exit(torch.__version__.split("+")[0] != "2.13.0")' 2>/dev/null \
  || "$PY" -m pip install -q --root-user-action=ignore torch==2.13.0
extra=""; ((test_extra)) && extra="[test,ray]"      # the tests also run record and eval on a local Ray instance
"$PY" -m pip install -q --root-user-action=ignore -e ".$extra"
echo "setup: done"
