#!/usr/bin/env bash
# The system packages the tests need, installed when missing (called by `make test`):
# Debian's chromium for the page tests (driven through Playwright, no browser download) and
# Mesa's EGL for the simulated camera (MuJoCo offscreen, MUJOCO_GL=egl). As root it installs
# them with apt; otherwise through sudo when that works without a password; else it says
# exactly what to run and stops.
set -euo pipefail
need=()
command -v chromium >/dev/null 2>&1 || need+=(chromium)
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL_mesa.so.0'; then
  need+=(libegl1 libegl-mesa0 libgl1-mesa-dri libgles2)
fi
[ "${#need[@]}" -eq 0 ] && exit 0
echo "make test: installing the system packages the tests need: ${need[*]}" >&2
if [ "$(id -u)" = 0 ]; then
  SUDO=""
elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
  SUDO="sudo -n"
else
  echo "make test: the page and camera tests need ${need[*]}; install them with" >&2
  echo "  sudo apt-get install --no-install-recommends ${need[*]}" >&2
  echo "and run make test again" >&2
  exit 1
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "make test: no apt-get here: install ${need[*]} with this system's package manager" >&2
  exit 1
fi
$SUDO apt-get update -q
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${need[@]}"
