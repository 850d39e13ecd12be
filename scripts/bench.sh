#!/usr/bin/env bash
# Builds Release and runs one benchmark (scripts/bench.sh NAME) or all of them, each with its
# peers side by side in one run. Every benchmark program ends with one line
# `bench NAME: key=value ...` that a script can read; this script keeps it last.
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
for n in "${names[@]}"; do targets="$targets xcal_bench_$n"; done
BUILD_TARGETS="${targets# } xcal" "$root/scripts/build.sh"
status=0
for n in "${names[@]}"; do
  exe="$BUILD_DIR/pipelines/bench/xcal_bench_$n"
  if [ ! -x "$exe" ]; then echo "bench.sh: no benchmark named '$n'" >&2; status=2; continue; fi
  echo "== benchmark $n"
  (cd "$BUILD_DIR" && XCAL_EXE="$BUILD_DIR/pipelines/xcal" XCAL_SOURCE_DIR="$root" "$exe") || status=$?
done
exit $status
