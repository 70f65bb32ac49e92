#!/usr/bin/env bash
# System libraries the Python wheels need but do not ship.
# open3d and pyrealsense2 link against libusb-1.0 (Debian/Ubuntu: libusb-1.0-0).
set -euo pipefail

missing=()
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  missing+=(libusb-1.0-0)
fi
[ ${#missing[@]} -eq 0 ] && exit 0

if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "headfit: installing system packages: ${missing[*]}" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
else
  echo "headfit: missing system libraries needed by open3d/pyrealsense2." >&2
  echo "  Install them first, e.g.: sudo apt-get update && sudo apt-get install -y ${missing[*]}" >&2
  echo "  (other systems: the package that provides libusb-1.0.so.0)" >&2
  exit 1
fi
