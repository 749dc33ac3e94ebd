#!/usr/bin/env bash
# Offscreen MuJoCo rendering needs Mesa's EGL (or OSMesa); the headless Rerun viewer (viewer
# screenshots and its tests) needs a Vulkan driver, Mesa's software one (lavapipe) on a CPU-only
# machine. A fresh machine may lack them: install from Debian when missing and we are allowed to;
# otherwise say what to install.
set -eu
have() { ldconfig -p 2>/dev/null | grep -q "$1"; }
pkgs=""
if ! (have 'libEGL.so.1' && have 'libEGL_mesa.so.0' && have 'libOSMesa.so'); then
  pkgs="libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libosmesa6"
fi
if ! (have 'libvulkan.so.1' && ls /usr/share/vulkan/icd.d/lvp_icd.*.json >/dev/null 2>&1); then
  pkgs="$pkgs libvulkan1 mesa-vulkan-drivers"
fi
[ -z "$pkgs" ] && exit 0
if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  echo "installing Mesa for offscreen rendering:$pkgs"
  DEBIAN_FRONTEND=noninteractive apt-get update -qq || true
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $pkgs >/dev/null
else
  echo "warning: Mesa EGL/OSMesa/Vulkan not found; rendering and viewer tests will skip. Install:$pkgs" >&2
fi
