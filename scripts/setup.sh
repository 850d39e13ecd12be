#!/usr/bin/env bash
# Installs every Debian package xcal needs to build, test, benchmark and plot. Idempotent: a
# package already installed is not fetched again; run as root (or with sudo available).
set -euo pipefail

packages=(
  build-essential cmake ninja-build pkg-config git
  libeigen3-dev libembree-dev libcgal-dev libpcl-dev libopencv-dev libtbb-dev
  libtomlplusplus-dev libhdf5-dev hdf5-tools libnanoflann-dev libcli11-dev nlohmann-json3-dev
  libfmt-dev libspdlog-dev libgtest-dev libgmock-dev libbenchmark-dev libgmp-dev libmpfr-dev
  python3-matplotlib python3-numpy python3-dev pybind11-dev python3-pytest
)
optional=(clang libclang-rt-14-dev chromium snakemake)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
want_optional=()
if [ "${XCAL_SETUP_OPTIONAL:-1}" = "1" ]; then
  for p in "${optional[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || want_optional+=("$p")
  done
fi

if [ ${#missing[@]} -eq 0 ] && [ ${#want_optional[@]} -eq 0 ]; then
  echo "setup: all packages present"
  exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
echo "setup: installing ${missing[*]} ${want_optional[*]}"
$SUDO apt-get update -qq
if [ ${#missing[@]} -gt 0 ]; then
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
if [ ${#want_optional[@]} -gt 0 ]; then
  # Optional tools (fuzzing with clang, headless rendering of report.html, the Snakemake
  # workflow of pipelines/workflows): a failure here does not stop the build, and the tests
  # that need them skip with a message.
  $SUDO apt-get install -y -qq --no-install-recommends "${want_optional[@]}" ||
    echo "setup: optional packages not installed: ${want_optional[*]}"
fi
echo "setup: done"
