#!/usr/bin/env bash
# The whole test suite on a fresh Debian machine: install packages, configure, build, ctest,
# then the decoder fuzzers (scripts/fuzz.sh: its own clang + ASan build, XCAL_FUZZ_RUNS runs of
# each fuzzer in the bar, default 10000: about 2.5 min on 2 cores; 0 skips it; without clang it
# says so and passes). A fuzzer finding fails the script like a failed test.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/setup.sh"
export BUILD_DIR=${BUILD_DIR:-$root/build}
"$root/scripts/build.sh"
cd "$BUILD_DIR"
ctest --output-on-failure --timeout 1200 -j "${JOBS:-$(nproc)}" "$@"
fuzz_runs=${XCAL_FUZZ_RUNS:-10000}
if [ "$fuzz_runs" -gt 0 ]; then "$root/scripts/fuzz.sh" "$fuzz_runs"; fi
