#!/usr/bin/env bash
# The whole test suite on a fresh Debian machine: install packages, configure, build, ctest.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/setup.sh"
export BUILD_DIR=${BUILD_DIR:-$root/build}
"$root/scripts/build.sh"
cd "$BUILD_DIR"
ctest --output-on-failure --timeout 1200 -j "${JOBS:-$(nproc)}" "$@"
