#!/usr/bin/env bash
# Fuzzes the LIDAR decoders with libFuzzer + AddressSanitizer: scripts/fuzz.sh [ITER].
# Configures a separate clang build (build-fuzz: -DXCAL_FUZZ=ON, no tests, no benchmarks),
# builds xcal_fuzz_ola_l2, xcal_fuzz_flash_frames and xcal_fuzz_telemetry, makes each one's seed
# corpus (the fuzzer itself writes valid files of the current formats), and runs each with
# -runs=ITER. Any crash, sanitizer report or escaped exception fails the script (exit 1); the
# input that did it is kept under build-fuzz/artifacts/.
# The stated bar: 20000 iterations (the default ITER) of every fuzzer without a crash.
# Without clang++ it says so and exits 0.
# Known (2026-12, Debian libhdf5 1.10.8): the flash fuzzer finds, within some 10^3-10^4 runs,
# heap-buffer-overflow reads inside libhdf5 itself (H5Aexists -> H5O__msg_iterate_real on a
# damaged object header), before any xcal code sees the data; so flash_frames does not yet
# pass the bar. ola_l2 and telemetry pass 20000 runs. A crash whose stack has no xcal frame
# is HDF5's; the input is kept under build-fuzz/artifacts/ for an upstream report.
set -uo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
iter=${1:-20000}
build=${FUZZ_BUILD_DIR:-$root/build-fuzz}
if ! command -v clang++ >/dev/null 2>&1 || ! command -v clang >/dev/null 2>&1; then
  echo "fuzz.sh: clang/clang++ not found: fuzzers not built, nothing run"
  exit 0
fi
generator=()
command -v ninja >/dev/null 2>&1 && generator=(-G Ninja)
if [ ! -f "$build/CMakeCache.txt" ]; then
  cmake -S "$root" -B "$build" "${generator[@]}" -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++ -DXCAL_FUZZ=ON \
    -DXCAL_BUILD_TESTS=OFF -DXCAL_BUILD_BENCHMARKS=OFF >/dev/null || exit 1
fi
# FUZZ_TARGETS="ola_l2 telemetry" runs a subset.
read -r -a names <<<"${FUZZ_TARGETS:-ola_l2 flash_frames telemetry}"
targets=()
for n in "${names[@]}"; do targets+=("xcal_fuzz_$n"); done
cmake --build "$build" --parallel "${JOBS:-2}" --target "${targets[@]}" || exit 1
status=0
mkdir -p "$build/artifacts"
# HDF5 1.10 leaks small blocks on some of its own error paths (malformed files); leaks in xcal's
# code are still reported.
printf 'leak:libhdf5_serial.so\nleak:libhdf5.so\n' >"$build/lsan.supp"
export LSAN_OPTIONS="suppressions=$build/lsan.supp:print_suppressions=0"
# A damaged HDF5 header can make libhdf5 ask malloc for absurd sizes (e.g. 8e18 bytes); glibc
# then returns NULL and HDF5 reports an error (xcal: InputError), which is what we want to test,
# whereas ASan by default aborts. Allocations xcal itself makes are bounded before they happen.
export ASAN_OPTIONS="allocator_may_return_null=1${ASAN_OPTIONS:+:$ASAN_OPTIONS}"
for n in "${names[@]}"; do
  exe="$build/pipelines/fuzz/xcal_fuzz_$n"
  seeds="$build/corpus/$n-seeds"
  work="$build/corpus/$n"
  rm -rf "$seeds" && mkdir -p "$seeds" "$work"
  XCAL_FUZZ_MAKE_SEEDS="$seeds" "$exe" >/dev/null 2>&1 || { echo "fuzz.sh: $n: seeds failed"; status=1; continue; }
  echo "== fuzz $n: $iter runs from $(ls "$seeds" | wc -l) seeds"
  if "$exe" "$work" "$seeds" -runs="$iter" -timeout=20 -rss_limit_mb=3072 \
      -artifact_prefix="$build/artifacts/$n-" -print_final_stats=1 >"$build/fuzz_$n.log" 2>&1; then
    grep -E "stat::number_of_executed_units|stat::peak_rss_mb" "$build/fuzz_$n.log" | tr '\n' ' '
    echo "-> ok"
  else
    echo "fuzz.sh: $n FAILED (log $build/fuzz_$n.log):"
    grep -E "ERROR|SUMMARY|deadly|Test unit written" "$build/fuzz_$n.log" | head -5
    status=1
  fi
done
exit $status
