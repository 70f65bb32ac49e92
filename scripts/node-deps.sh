#!/usr/bin/env bash
# Node.js and npm build the report's 3D viewer (viewer/); Debian: nodejs, npm.
set -euo pipefail
command -v npm >/dev/null 2>&1 && command -v node >/dev/null 2>&1 && exit 0
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "headfit: installing nodejs and npm (they build the report's 3D viewer)" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends nodejs npm >/dev/null
else
  echo "headfit: node and npm are needed to build the report's 3D viewer." >&2
  echo "  Install them first, e.g.: sudo apt-get update && sudo apt-get install -y nodejs npm" >&2
  exit 1
fi
