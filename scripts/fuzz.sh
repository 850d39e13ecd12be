#!/usr/bin/env bash
# Fuzzes the decoders with libFuzzer + AddressSanitizer: scripts/fuzz.sh [ITER].
# Configures a separate clang build (FUZZ_BUILD_DIR, default build-fuzz: -DXCAL_FUZZ=ON, no
# tests, no benchmarks), builds the fuzzers, makes each one's seed corpus (the fuzzer itself
# writes inputs of the current formats) and runs each with -runs=ITER. Any crash, sanitizer
# report, leak in xcal code, escaped exception or broken oracle fails the script (exit 1); the
# input that did it is kept under $FUZZ_BUILD_DIR/artifacts/.
#
# The bar (the default FUZZ_TARGETS): ola_l2 (OLA Level 2 records and PDS4 labels, raw bytes),
# telemetry (CSV, raw bytes), flash_structure (structure-aware flash HDF5: the input steers
# the HDF5 C API into well-formed files with hostile content, see fuzz_flash_structure.cpp)
# and flash_frames (raw bytes -> .h5 -> the isolated flash decoder of `xcal run`,
# pipelines/isolated_decode.hpp: the decoder child is the fuzzer binary itself), ITER runs each
# without a finding; flash_frames runs ITER / FLASH_FRAMES_DIVISOR (default 20) times, as every
# run starts a child process; spice_daf (SPK/CK DAF and DSK DAS bytes -> lidar/spice, both
# byte orders in the seeds) and spice_text (text kernels and meta-kernels -> KernelSet) too.
# scripts/test.sh runs this after ctest with ITER = 10000 (timings: docs/performance.md, "Tests
# and fuzzing"; flash_frames is the slowest per run, each run an AddressSanitizer process
# start); the default ITER here, 20000, is the longer run to make before a release.
#
# flash_frames: on its own, in one process, raw bytes find within some 10^3-10^4 runs
# heap-buffer-overflow reads inside Debian's libhdf5 1.10.8 itself (H5Aexists ->
# H5O__msg_iterate_real on a damaged object header), before any xcal code sees data. Through
# the isolated decoder those happen in the child and are contained: a pass. A crash of the
# fuzzer process, an escaped exception, malformed framing from a child that exited normally or
# an internal failure of the child is a finding. XCAL_FUZZ_IN_PROCESS=1 runs the old in-process
# harness on purpose, to hunt libhdf5's crashes (FUZZ_TARGETS=flash_frames
# XCAL_FUZZ_IN_PROCESS=1 scripts/fuzz.sh 5000); the script then says for each crash whether its
# top frame is in libhdf5 (report upstream; keep the input in fixtures/flash_crashes/, which
# tests/pipelines/isolated_run_test.cpp replays through `xcal run`) or in xcal (fix it).
#
# Without clang/clang++ it says so and exits 0.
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
read -r -a names <<<"${FUZZ_TARGETS:-ola_l2 telemetry flash_structure flash_frames spice_daf spice_text}"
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
# The fuzzers write their inputs to files (the readers take paths): in RAM where possible, in
# a folder of this run that goes when the script ends.
scratch_parent=${TMPDIR:-/tmp}
if [ -z "${TMPDIR:-}" ] && [ -d /dev/shm ] && [ -w /dev/shm ]; then scratch_parent=/dev/shm; fi
scratch=$(mktemp -d "$scratch_parent/xcal-fuzz.XXXXXX") || exit 1
trap 'rm -rf "$scratch"' EXIT
export TMPDIR=$scratch
for n in "${names[@]}"; do
  exe="$build/pipelines/fuzz/xcal_fuzz_$n"
  seeds="$build/corpus/$n-seeds"
  work="$build/corpus/$n"
  rm -rf "$seeds" && mkdir -p "$seeds" "$work"
  XCAL_FUZZ_MAKE_SEEDS="$seeds" "$exe" >/dev/null 2>&1 || { echo "fuzz.sh: $n: seeds failed"; status=1; continue; }
  # Through the isolated decoder, the inputs known to crash libhdf5 come first: each must be
  # contained.
  if [ "$n" = flash_frames ] && [ "${XCAL_FUZZ_IN_PROCESS:-0}" != 1 ]; then
    cp "$root"/fixtures/flash_crashes/*.h5 "$seeds"/
  fi
  runs=$iter
  if [ "$n" = flash_frames ] && [ "${XCAL_FUZZ_IN_PROCESS:-0}" != 1 ]; then
    runs=$((iter / ${FLASH_FRAMES_DIVISOR:-20}))
    [ "$runs" -lt 1 ] && runs=1
  fi
  # The DAF/DAS reader is cheap per input and guards every binary kernel a mission delivers: at
  # least 10^6 executions in CI's run (ITER = 10000 there), SPICE_DAF_MULTIPLIER x ITER in all.
  if [ "$n" = spice_daf ]; then runs=$((iter * ${SPICE_DAF_MULTIPLIER:-100})); fi
  echo "== fuzz $n: $runs runs from $(ls "$seeds" | wc -l) seeds"
  t0=$SECONDS
  if "$exe" "$work" "$seeds" -runs="$runs" -timeout=20 -rss_limit_mb=3072 \
      -artifact_prefix="$build/artifacts/$n-" -print_final_stats=1 >"$build/fuzz_$n.log" 2>&1; then
    grep -E "stat::number_of_executed_units|stat::peak_rss_mb" "$build/fuzz_$n.log" | tr '\n' ' '
    echo "$((SECONDS - t0)) s -> ok"
  else
    echo "fuzz.sh: $n FAILED after $((SECONDS - t0)) s (log $build/fuzz_$n.log):"
    grep -E "ERROR|SUMMARY|deadly|fuzz_flash_structure:|fuzz_flash_frames:|Test unit written" "$build/fuzz_$n.log" | head -5
    # The first stack frame that is neither the sanitizer's nor libFuzzer's (those sit in the
    # fuzzer binary without a source line): libhdf5 or xcal?
    top=$(grep -E "^ +#[0-9]+ " "$build/fuzz_$n.log" |
      grep -v -E "xcal_fuzz_[a-z0-9_]+\+0x|compiler-rt|__sanitizer|__asan" | head -1)
    case "$top" in
      *libhdf5*) echo "fuzz.sh: $n: the crash is inside libhdf5 (not xcal code): $top" ;;
      "") ;;
      *) echo "fuzz.sh: $n: top frame: $top" ;;
    esac
    status=1
  fi
done
exit $status
