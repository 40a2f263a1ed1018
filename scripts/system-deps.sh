#!/usr/bin/env bash
# Installs the one system library hoi needs: libusb-1.0 (imported by open3d-cpu).
set -euo pipefail
if ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  exit 0
fi
if command -v apt-get >/dev/null 2>&1; then
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
  echo "hoi: installing libusb-1.0-0 (needed by open3d) with apt-get" >&2
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
else
  echo "hoi: please install libusb-1.0 with your system's package manager (open3d needs it)" >&2
  exit 1
fi
