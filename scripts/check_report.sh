#!/usr/bin/env bash
# Checks an `xcal run` output folder's report.html: renders it headless with Chromium to
# OUT/report_screenshot.png, then checks (with /usr/bin/python3) that
#  - every scan of report.json has its four figures (prefit, cloud, intensity, range) as embedded
#    PNG <img> tags with data-scan, data-figure and an alt text naming the scan; a figure may be a
#    "not available" note only when its source table is absent or the scan's status is not "ok";
#  - every flash scan also has its SG-detrended series and residual histograms ("sg", "hist");
#  - the campaign figures are there (GNC-1/GNC-2/OLA comparison, trajectory correction over the
#    campaign, campaign-wide residual against range), and the reason of every failed scan;
#  - the sections exist: requirement check, range bias and boresight, trajectory correction,
#    campaign-wide residual against range, precision, and "Estimate against the simulator's
#    truth" when report.json has truth_comparison;
#  - a reference instrument (report.json instruments[].reference) is shown as "reference
#    (a priori)", never with a PASS on its bias or a "+- 0.000" sigma;
#  - no number in the page text has more than 6 significant digits and none is printed in
#    exponent form (3.3e-05); the figure summary names every missing figure;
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
import base64, html.parser, json, os, re, sys

out, shot = sys.argv[1], sys.argv[2]
errors = []


class Collect(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs, self.missing, self.external = [], [], []
        self.ids, self.text, self._skip = set(), [], 0

    def handle_endtag(self, tag):
        if tag in ("style", "script"):
            self._skip -= 1

    def handle_data(self, data):
        if self._skip <= 0:
            self.text.append(data)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag in ("style", "script"):
            self._skip += 1
        if a.get("id"):
            self.ids.add(a["id"])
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
    rep, scans = {}, []
if not isinstance(rep, dict):
    rep = {}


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
    if flash:
        source["sg"] = source["hist"] = source["prefit"]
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
ok_scans = [s for s in scans if s.get("status") == "ok"]
has_tc = any(isinstance((s.get("calibration") or {}).get("trajectory_correction_m"), list)
             for s in scans)
for kind, needed, title in (("trajectory", has_tc, "trajectory correction over the campaign"),
                            ("range", bool(ok_scans), "campaign-wide residual against range")):
    key = ("campaign", kind)
    if key not in imgs and (needed or key not in placeholders):
        errors.append("the %s figure is missing" % title)

sections = {"requirement": "Requirement check", "calibration": "Range bias and boresight",
            "trajectory": "Trajectory correction over the campaign",
            "campaign-range": "Residual against range, campaign-wide",
            "precision": "Precision"}
if p.missing:
    sections["missing-figures"] = "summary of the missing figures"
if rep.get("truth_comparison") is not None:
    sections["truth"] = "Estimate against the simulator's truth"
for sid, title in sections.items():
    if sid and sid not in p.ids:
        errors.append("section '%s' (id %s) is missing" % (title, sid))

page = " ".join(p.text)
page = re.sub(r"\s+", " ", page)
refs = [i.get("name") for i in (rep.get("instruments") or []) if isinstance(i, dict)
        and i.get("reference") is True]
if refs and "reference (a priori)" not in page:
    errors.append("reference instrument(s) %s not shown as 'reference (a priori)'"
                  % ", ".join(map(str, refs)))
for m in re.finditer(r"\u00b1 0\.0+(?![0-9])", page):
    errors.append("a sigma printed as zero: ...%s..." % page[max(0, m.start() - 40):m.end() + 10])
    break

# Numbers for people: no exponent form, at most 6 significant digits. Thousands separators
# group one integer ("31,983"); dates and times split into their fields.
NUMBER = re.compile(r"(?<![\w.])(?:\d{1,3}(?:,\d{3})+|\d+)(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w])")
bad = []
for m in NUMBER.finditer(page):
    tok = m.group(0)
    if re.search(r"\d[eE][-+]?\d", tok):
        bad.append((tok, "exponent form"))
        continue
    mant = tok.replace(",", "")
    digits = mant.replace(".", "").lstrip("0")
    if "." not in mant:
        digits = digits.rstrip("0")
    if len(digits) > 6:
        bad.append((tok, "%d significant digits" % len(digits)))
for tok, why in bad[:10]:
    i = page.find(tok)
    errors.append("number %s in the page text (%s): ...%s..." % (tok, why,
                                                                page[max(0, i - 50):i + 30]))
if len(bad) > 10:
    errors.append("... and %d more such numbers" % (len(bad) - 10))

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
print("check_report: ok: %d scans, %d scan figures + campaign figures, numbers checked, "
      "screenshot %s" % (len(scans), n_expected, shot))
PY
