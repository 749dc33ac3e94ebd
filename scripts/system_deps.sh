#!/usr/bin/env bash
# Offscreen MuJoCo rendering needs Mesa's EGL (or OSMesa). A fresh machine may lack them:
# install from Debian when missing and we are allowed to; otherwise say what to install.
set -eu
have() { ldconfig -p 2>/dev/null | grep -q "$1"; }
if have 'libEGL.so.1' && have 'libEGL_mesa.so.0' && have 'libOSMesa.so'; then
  exit 0
fi
pkgs="libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libosmesa6"
if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  echo "installing Mesa for offscreen rendering: $pkgs"
  DEBIAN_FRONTEND=noninteractive apt-get update -qq || true
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $pkgs >/dev/null
else
  echo "warning: Mesa EGL/OSMesa not found; rendering tests will skip. Install: $pkgs" >&2
fi
