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
rm -rf "$out/campaign"
"$xcal" simulate --preset "$preset" --seed "${SEED:-1}" --out "$out/campaign"
# The campaign's truth goes with it: the report then sets every estimate against the truth.
"$xcal" run "$out/campaign/campaign.toml" --out "$out/run" --truth "$out/campaign/truth.json" \
  --force
echo "$out/run/report.html"
