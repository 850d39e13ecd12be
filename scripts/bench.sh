#!/usr/bin/env bash
# Builds Release and runs one benchmark (scripts/bench.sh NAME) or all of them, each with its
# peers side by side in one run. Every benchmark program ends with one line
# `bench NAME: key=value ...` that a script can read; this script keeps it last.
# `accuracy` (not among "all": ~10-20 minutes) is the Monte Carlo accuracy of the calibration:
# scripts/accuracy.py simulates and runs 24 `hard` campaigns (seeds 1-24, 2 at once, in a
# temporary folder removed afterwards) and compares every report with its truth
# (docs/statistics.md). XCAL_ACCURACY_SEEDS (e.g. 1-8) overrides the seeds.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/setup.sh" >/dev/null
export BUILD_DIR=${BUILD_DIR:-$root/build-release}
export BUILD_TYPE=Release
names=("$@")
if [ ${#names[@]} -eq 0 ]; then
  names=()
  for f in "$root"/pipelines/bench/bench_*.cpp; do
    n=$(basename "$f" .cpp); names+=("${n#bench_}")
  done
fi
targets=""
for n in "${names[@]}"; do [ "$n" = accuracy ] || targets="$targets xcal_bench_$n"; done
BUILD_TARGETS="${targets# } xcal" "$root/scripts/build.sh"
status=0
for n in "${names[@]}"; do
  if [ "$n" = accuracy ]; then
    echo "== benchmark accuracy"
    /usr/bin/python3 "$root/scripts/accuracy.py" bench --xcal "$BUILD_DIR/pipelines/xcal" \
      --preset hard --seeds "${XCAL_ACCURACY_SEEDS:-1-24}" --jobs 2 || status=$?
    continue
  fi
  exe="$BUILD_DIR/pipelines/bench/xcal_bench_$n"
  if [ ! -x "$exe" ]; then echo "bench.sh: no benchmark named '$n'" >&2; status=2; continue; fi
  echo "== benchmark $n"
  (cd "$BUILD_DIR" && XCAL_EXE="$BUILD_DIR/pipelines/xcal" XCAL_SOURCE_DIR="$root" "$exe") || status=$?
done
exit $status
