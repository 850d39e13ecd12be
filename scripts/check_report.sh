#!/usr/bin/env bash
# Checks an `xcal run` output folder's report.html: renders it headless with Chromium to
# OUT/report_screenshot.png, then checks (with /usr/bin/python3) that
#  - every scan of report.json has its four figures (prefit, cloud, intensity, range) as embedded
#    PNG <img> tags with data-scan, data-figure and an alt text naming the scan; a figure may be a
#    "not available" note only when its source table is absent or the scan's status is not "ok";
#  - the GNC-1/GNC-2/OLA comparison figure is there, and the reason of every failed scan;
#  - nothing is loaded from outside the file (no src/href other than data: and #anchors);
#  - the screenshot is not blank.
# Exit 0 when all checks pass; 1 with one line per failed check on stderr; 2 on usage.
#
# Usage: scripts/check_report.sh OUT      (env: SCREEN_W=1400 SCREEN_H=6000, CHROMIUM=...)
set -euo pipefail

if [[ $# -ne 1 ]]; then
  echo "usage: $0 OUT" >&2
  exit 2
fi
out=$1
html="$out/report.html"
if [[ ! -f "$html" ]]; then
  echo "check_report: $html is missing" >&2
  exit 1
fi
chromium=${CHROMIUM:-/usr/bin/chromium}
shot="$out/report_screenshot.png"
tmp_shot="$out/.report_screenshot.tmp.png"
profile=$(mktemp -d)
trap 'rm -rf "$profile" "$tmp_shot"' EXIT

abs_html=$(cd "$(dirname "$html")" && pwd)/$(basename "$html")
if ! timeout 180 "$chromium" --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
  --disable-background-networking --disable-component-update --disable-sync \
  --hide-scrollbars --user-data-dir="$profile" --screenshot="$tmp_shot" \
  --window-size="${SCREEN_W:-1400},${SCREEN_H:-6000}" "file://$abs_html" \
  >"$profile/chromium.log" 2>&1 || [[ ! -s "$tmp_shot" ]]; then
  echo "check_report: chromium could not render $html: $(tail -n 1 "$profile/chromium.log")" >&2
  exit 1
fi
mv -f "$tmp_shot" "$shot"

/usr/bin/python3 - "$out" "$shot" <<'PY'
import base64, html.parser, json, os, sys

out, shot = sys.argv[1], sys.argv[2]
errors = []


class Collect(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs, self.missing, self.external = [], [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a)
        if tag == "div" and "missing" in (a.get("class") or "").split() and "data-figure" in a:
            self.missing.append(a)
        for k in ("src", "href"):
            v = (a.get(k) or "").strip().lower()
            if tag == "a" and k == "href":  # a link is not a resource
                continue
            if v and not v.startswith("data:") and not v.startswith("#"):
                self.external.append("%s %s=%s" % (tag, k, v[:60]))
        if tag in ("script", "link", "iframe", "object", "embed") and \
                (a.get("src") or a.get("href")):
            self.external.append(tag)


with open(os.path.join(out, "report.html"), encoding="utf-8") as f:
    text = f.read()
p = Collect()
p.feed(text)
if "@import" in text or "url(http" in text:
    p.external.append("CSS import or url()")
for e in p.external:
    errors.append("external resource in report.html: %s" % e)

imgs = {}
for a in p.imgs:
    key = (a.get("data-scan"), a.get("data-figure"))
    src = a.get("src") or ""
    if not src.startswith("data:image/png;base64,"):
        errors.append("img %s is not an embedded PNG" % (key,))
        continue
    try:
        data = base64.b64decode(src.split(",", 1)[1], validate=True)
    except Exception as ex:
        errors.append("img %s: bad base64: %s" % (key, ex))
        continue
    if not data.startswith(b"\x89PNG\r\n\x1a\n") or len(data) < 1000:
        errors.append("img %s: not a PNG or implausibly small (%d bytes)" % (key, len(data)))
    if not (a.get("alt") or "").strip():
        errors.append("img %s has no alt text" % (key,))
    imgs[key] = a
placeholders = {(a.get("data-scan"), a.get("data-figure")) for a in p.missing}

try:
    with open(os.path.join(out, "report.json"), encoding="utf-8") as f:
        rep = json.load(f)
    scans = [s for s in rep.get("scans", []) if isinstance(s, dict)]
except Exception as ex:
    errors.append("report.json unreadable: %s" % ex)
    scans = []


def exists(scan, keys, name):
    """Same lookup as report.py: "tables" paths relative to the scan folder or OUT, else the
    default OUT/scans/<id>/<name>."""
    tables = scan.get("tables") if isinstance(scan.get("tables"), dict) else {}
    scan_dir = os.path.join(out, "scans", str(scan.get("id")))
    cands = [os.path.join(scan_dir, name)]
    for k in keys:
        rel = tables.get(k)
        if isinstance(rel, str) and rel:
            cands += [os.path.join(scan_dir, rel), os.path.join(out, rel)]
    return any(os.path.isfile(c) for c in cands)


n_expected = 0
for s in scans:
    sid = str(s.get("id"))
    flash = s.get("kind") == "flash"
    source = {"prefit": exists(s, ["prefit"], "prefit.csv"),
              "cloud": exists(s, ["registered_csv", "registered"], "registered.csv")}
    samples = exists(s, ["pixels"], "pixels.csv") if flash else source["prefit"]
    source["intensity"] = source["range"] = samples
    for kind, have_table in source.items():
        key = (sid, kind)
        if key in imgs:
            n_expected += 1
            alt = imgs[key].get("alt", "")
            if sid not in alt:
                errors.append("figure %s/%s: alt text %r does not name the scan" % (sid, kind, alt))
        elif have_table and s.get("status") == "ok":
            errors.append("figure %s/%s missing although its table exists%s" % (
                sid, kind, " (placeholder shown instead)" if key in placeholders else ""))
        elif key not in placeholders:
            errors.append("figure %s/%s: neither an image nor a 'not available' note" % (sid, kind))
    if s.get("status") != "ok":
        reason = s.get("reason")
        import html as h
        if isinstance(reason, str) and reason and h.escape(reason, quote=True) not in text:
            errors.append("failed scan %s: its reason is not in the report" % sid)
if ("campaign", "comparison") not in imgs and (scans or ("campaign", "comparison")
                                                not in placeholders):
    errors.append("the GNC-1/GNC-2/OLA comparison figure is missing")

# The screenshot must show something: enough non-background pixels and some contrast.
try:
    from PIL import Image
    import numpy as np

    im = np.asarray(Image.open(shot).convert("L"), dtype=float)
    bg = np.median(im)
    frac = float(np.mean(np.abs(im - bg) > 24))
    if im.std() < 5 or frac < 0.01:
        errors.append("screenshot %s looks blank (sd %.1f, %.2f%% non-background pixels)"
                      % (shot, im.std(), 100 * frac))
except Exception as ex:
    errors.append("screenshot %s unreadable: %s" % (shot, ex))

if errors:
    for e in errors:
        print("check_report: " + e, file=sys.stderr)
    sys.exit(1)
print("check_report: ok: %d scans, %d scan figures + comparison, screenshot %s"
      % (len(scans), n_expected, shot))
PY
