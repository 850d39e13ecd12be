#!/usr/bin/env bash
# The main job on the embedded default: install, build, simulate a campaign, calibrate it, and
# print the path of report.html. PRESET=orbital-b for the paper's full campaign.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/setup.sh"
export BUILD_DIR=${BUILD_DIR:-$root/build}
BUILD_TARGETS=xcal "$root/scripts/build.sh"
preset=${PRESET:-quick}
out=${OUT:-$root/out/demo-$preset}
xcal="$BUILD_DIR/pipelines/xcal"
"$xcal" simulate --preset "$preset" --seed "${SEED:-1}" --out "$out/campaign"
"$xcal" run "$out/campaign/campaign.toml" --out "$out/run"
echo "$out/run/report.html"
