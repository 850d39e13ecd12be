#!/usr/bin/python3
"""Figures and the self-contained HTML calibration report of an `xcal run` output folder.

Usage: report.py [--strict] OUT     or     report.py --self-test

Reads OUT/report.json (docs/formats.md plus the extras in docs/formats.md, "Outputs of xcal
run") and the per-scan tables under OUT/scans/<id>/, writes OUT/figures/*.png and
OUT/report.html (figures embedded as base64 PNG, CSS inline, no external resources). Every file
is written to a temporary name and renamed. Missing optional tables, failed scans and null
values never stop the report: the affected figure or cell says what is missing, and the page
lists every missing figure with its reason (docs/pipeline.md, "report.html").

Exit status: 0 when report.html was written (also when figures are missing, e.g. without
matplotlib; each figure that failed is a line on stderr); with --strict (or XCAL_REPORT_STRICT=1)
1 when a figure failed to draw; 2 with one line on stderr when OUT/report.json is missing or not
an xcal report; 1 on an internal error. `report.py --self-test` checks the numerics.
"""
import base64
import datetime
import html
import io
import json
import math
import numbers
import os
import re
import sys
import tempfile
import time

MAX_SCATTER_POINTS = 50000  # per plotted scatter (every k-th point); the tables keep everything
MAX_READ_ROWS = 50000  # a larger table is read every k-th row (k = ceil(rows / this))
CLOUD_CELLS_ACROSS = 300  # registered clouds are drawn as an image this many cells wide
CLOUD_DPI = 85  # the cloud figures are tall, and their hillshade compresses poorly: fewer pixels
FIG_DPI = 100  # 11-inch figures 1100 px wide: the page's width; each 10 dpi costs ~8 % CPU
INSTRUMENT_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"]
JUMP_COLOUR = "#d62728"


class ReportInputError(Exception):
    """report.json is missing or is not an xcal report: exit 2."""


class Unavailable(Exception):
    """A figure cannot be drawn (missing table or column); the message says why."""


# ----------------------------------------------------------------------------------------------
# Values that may be null, missing, NaN or of the wrong type.

def num(x):
    """A finite float, or None (null, missing, NaN, Infinity, bool, string)."""
    if isinstance(x, bool) or x is None:
        return None
    if isinstance(x, numbers.Real):  # numpy scalars included
        x = float(x)
        return x if math.isfinite(x) else None
    return None


def get(d, *keys):
    """Nested lookup that returns None instead of raising."""
    for k in keys:
        if isinstance(d, dict):
            d = d.get(k)
        elif isinstance(d, list) and isinstance(k, int) and -len(d) <= k < len(d):
            d = d[k]
        else:
            return None
    return d


def vec(x, n):
    """A list of n values (each a float or None) from a JSON array that may be short or null."""
    if not isinstance(x, list):
        return [None] * n
    return [num(x[i]) if i < len(x) else None for i in range(n)]


DASH = "\u2014"


MAX_SIG_DIGITS = 6  # no number in the page carries more (scripts/check_report.sh checks it)
# Decimals per unit: metres to the millimetre, millidegrees to 1/100, seconds to 1/10, percent
# to 1/100, rates in micrometres per second to 1/100.
DECIMALS = {"m": 3, "mdeg": 2, "s": 1, "%": 2, "\u00b5m/s": 2, "DN": 0, "mm": 1}


def _decimals_for(v, nd):
    """At most MAX_SIG_DIGITS significant digits: fewer decimals for large magnitudes."""
    if v == 0:
        return nd
    int_digits = max(1, int(math.floor(math.log10(abs(v)))) + 1)
    return max(0, min(nd, MAX_SIG_DIGITS - int_digits))


def fmt(x, nd=3, unit="", signed=False):
    """A number for people: fixed decimals (nd, or DECIMALS[unit] when nd is None), never an
    exponent below 1e6, never more than MAX_SIG_DIGITS significant digits, no "-0.000"."""
    v = num(x)
    if v is None:
        return DASH
    if nd is None:
        nd = DECIMALS.get(unit, 3)
    if abs(v) >= 10 ** MAX_SIG_DIGITS:
        s = "%.3e" % v
    else:
        d = _decimals_for(v, nd)
        s = "%.*f" % (d, v)
        if float(s) == 0.0:
            s = s.lstrip("-")
        elif signed and v > 0:
            s = "+" + s
    return s + (" " + unit if unit else "")


def fmt_int(x):
    """Counts: exact with thousands separators below a million, else in millions (the exact
    values are in report.json)."""
    v = num(x)
    if v is None:
        return DASH
    if abs(v) >= 10 ** MAX_SIG_DIGITS:
        return "%.3f M" % (v / 1e6)
    return "{:,}".format(int(round(v)))


def fmt_pct(frac, nd=2):
    v = num(frac)
    return DASH if v is None else fmt(100.0 * v, nd) + " %"


def fmt_pm(v, s, nd=3, unit="", signed=True):
    """An estimate with its 1-sigma: "+0.412 \u00b1 0.006 m". When the sigma would round to zero
    the decimals grow (at most 3 more) until it shows; a sigma of exactly zero or null is said
    in words, never printed as "\u00b1 0.000"."""
    if num(v) is None:
        return DASH
    if nd is None:
        nd = DECIMALS.get(unit, 3)
    sv = num(s)
    u = " " + unit if unit else ""
    if sv is None:
        return fmt(v, nd, signed=signed) + " \u00b1 " + DASH + u
    if sv == 0:
        return fmt(v, nd, signed=signed) + u + " (no \u03c3: fixed)"
    if sv > 0:
        need_nd = int(math.ceil(-math.log10(sv))) if sv < 1 else 0
        nd = min(max(nd, need_nd), nd + 3)
    return fmt(v, nd, signed=signed) + " \u00b1 " + fmt(abs(sv), nd) + u


def fmt_vec(values, nd=3, unit="", sigmas=None, signed=True):
    """Components of a vector, each with its sigma when given: "(+0.012 \u00b1 0.004, ...) m"."""
    vals = values if isinstance(values, list) else []
    if not vals:
        return DASH
    parts = []
    for k, x in enumerate(vals):
        s = sigmas[k] if isinstance(sigmas, list) and k < len(sigmas) else None
        parts.append(fmt_pm(x, s, nd, signed=signed) if s is not None
                     else fmt(x, nd, signed=signed))
    return ", ".join(parts) + (" " + unit if unit else "")


_NUMBER_IN_TEXT = re.compile(r"(?<![\w.])[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w.])")


def human_text(text):
    """The pipeline's own words with its numbers for people: a number in exponent form or with
    more than MAX_SIG_DIGITS significant digits is written positionally, rounded to
    MAX_SIG_DIGITS significant digits ("1e-06" -> "0.000001"); the words are unchanged."""
    import numpy as np

    def one(m):
        tok = m.group(0)
        digits = re.sub(r"[eE].*", "", tok).lstrip("+-").replace(".", "").lstrip("0")
        if "e" not in tok.lower() and len(digits) <= MAX_SIG_DIGITS:
            return tok
        try:
            v = float(tok)
        except ValueError:
            return tok
        if not math.isfinite(v) or abs(v) >= 10 ** MAX_SIG_DIGITS:
            return tok
        return np.format_float_positional(v, precision=MAX_SIG_DIGITS, unique=True,
                                          fractional=False, trim="-")

    return _NUMBER_IN_TEXT.sub(one, str(text))


REFERENCE_BADGE = '<span class="badge ref">reference (a priori)</span>'


def is_reference_instrument(ctx, name):
    """OLA: report.json marks it `reference: true`; older reports: every scan is scanning."""
    for i in ctx.instruments:
        if i.get("name") == name and i.get("reference") is True:
            return True
    kinds = {s.get("kind") for s in ctx.scans if s.get("instrument") == name}
    return kinds == {"scanning"}


def is_reference_scan(ctx, s):
    return s.get("kind") == "scanning" or is_reference_instrument(ctx, s.get("instrument"))


def esc(x):
    return html.escape("" if x is None else str(x), quote=True)


def badge(ok):
    if ok is True:
        return '<span class="badge pass">PASS</span>'
    if ok is False:
        return '<span class="badge fail">FAIL</span>'
    return '<span class="badge na">n/a</span>'


def safe_name(s):
    return re.sub(r"[^A-Za-z0-9._-]", "_", str(s)) or "scan"


def abbreviate_frames(frames, max_runs=8):
    """[3, 4, 5, 9, 20, 21] -> '3-5, 9, 20-21'; long lists keep the first and last runs."""
    vals = sorted({int(v) for v in frames if num(v) is not None})
    if not vals:
        return DASH
    runs = []
    start = prev = vals[0]
    for v in vals[1:]:
        if v == prev + 1:
            prev = v
            continue
        runs.append((start, prev))
        start = prev = v
    runs.append((start, prev))
    txt = ["%d" % a if a == b else "%d\u2013%d" % (a, b) for a, b in runs]
    if len(txt) > max_runs:
        txt = txt[:max_runs - 2] + ["\u2026"] + txt[-2:]
    return ", ".join(txt) + " (%d frames)" % len(vals)


# ----------------------------------------------------------------------------------------------
# Tables.

_CSV_CACHE = {}


def read_csv(path, text_columns=(), max_rows=MAX_READ_ROWS):
    """A CSV of docs/formats.md ("Outputs of xcal run"): '#' comment lines, a header, numbers; an
    empty field or 'nan' is NaN. Returns {column: numpy array}; text_columns stay strings. A
    table of more than max_rows data rows is read every k-th row, k = ceil(rows / max_rows),
    from the first (deterministic); "_rows_total" and "_step" say so. Each file is read once
    (several figures share a table); callers must not modify the arrays."""
    key = (os.path.abspath(path), tuple(text_columns), max_rows)
    if key not in _CSV_CACHE:
        try:
            _CSV_CACHE[key] = _read_csv(path, text_columns, max_rows)
        except Unavailable as ex:
            _CSV_CACHE[key] = ex
    v = _CSV_CACHE[key]
    if isinstance(v, Exception):
        raise v
    return v


_SUMMARY_ROWS = re.compile(rb"#\s*--tables summary: every (\d+)-th of (\d+) rows")


def _read_csv(path, text_columns, max_rows=None):
    """Reads the bytes once; finds the rows with numpy (newlines, comment and empty lines, every
    k-th row) and parses only the rows kept, as bytes (no decoding, no line splitting in Python
    in the common case)."""
    import numpy as np

    if not os.path.isfile(path):
        raise Unavailable("table %s is missing" % os.path.basename(path))
    with open(path, "rb") as f:
        raw = f.read()
    # The header is the first non-comment line. A table that `xcal run --tables summary` cut
    # says above it which rows it kept (every k-th of n, the rows read here of the full table).
    pos = 0
    header = None
    written_step, written_total = 1, None
    while pos < len(raw):
        end = raw.find(b"\n", pos)
        end = len(raw) if end < 0 else end
        ln = raw[pos:end].strip()
        pos = end + 1
        m = _SUMMARY_ROWS.match(ln)
        if m:
            written_step, written_total = int(m.group(1)), int(m.group(2))
        if ln and not ln.startswith(b"#"):
            header = [h.strip() for h in ln.decode("utf-8", "replace").split(",")]
            break
    if header is None:
        raise Unavailable("table %s is empty (no header)" % os.path.basename(path))
    pos = min(pos, len(raw))
    buf = np.frombuffer(raw, np.uint8)
    nl = pos + np.flatnonzero(buf[pos:] == 10)
    starts = np.concatenate(([pos], nl + 1))
    ends = np.concatenate((nl, [len(raw)]))
    if b"\r" in raw:
        cr = (ends > starts) & (buf[np.maximum(ends - 1, 0)] == 13)
        ends = ends - cr
    keep = ends > starts  # empty lines
    if keep.any():
        keep[keep] &= buf[starts[keep]] != ord("#")  # comment lines in the body
    # The kept rows are one run of bytes unless a comment or empty line sits between them (the
    # empty "line" after the final newline does not count).
    kept = np.flatnonzero(keep)
    contiguous = kept.size == 0 or bool(keep[kept[0]:kept[-1] + 1].all())
    starts, ends = starts[keep], ends[keep]
    rows_total = int(starts.size)
    step = 1
    if max_rows and rows_total > max_rows:
        step = -(-rows_total // max_rows)
        starts, ends = starts[::step], ends[::step]
        contiguous = False
    if rows_total == 0:
        body = b""
    elif contiguous and b"\r" not in raw:
        body = raw[starts[0]:ends[-1]]
    else:
        body = b"\n".join([raw[a:b] for a, b in zip(starts.tolist(), ends.tolist())])
    out = _parse_csv_body(path, body, header, text_columns)
    out["_rows_total"] = rows_total if written_total is None else written_total
    out["_step"] = step * written_step
    return out


def _parse_csv_body(path, body, header, text_columns):
    """Data rows (bytes, one per line, no comments or empty lines) -> {column: array}."""
    import numpy as np

    if not body.strip():
        return {h: np.empty(0, dtype=(str if h in text_columns else float)) for h in header}
    if b",," in body or b",\n" in body or body.endswith(b",") or body.startswith(b",") \
            or b"\n," in body:
        # Empty fields to "nan" with C-speed replaces (a regex over a 200 000-row table cost
        # seconds): line ends, line starts, then runs of commas (non-overlapping, so repeat).
        body = body.replace(b",\n", b",nan\n").replace(b"\n,", b"\nnan,")
        while b",," in body:
            body = body.replace(b",,", b",nan,")
        if body.startswith(b","):
            body = b"nan" + body
        if body.endswith(b","):
            body += b"nan"
    fast = _read_csv_fast(body, header, text_columns)
    if fast is not None:
        return fast
    text = body.decode("utf-8", "replace")
    num_idx = [i for i, h in enumerate(header) if h not in text_columns]
    out = {}
    try:
        if num_idx:
            a = np.loadtxt(io.StringIO(text), delimiter=",", usecols=num_idx, ndmin=2,
                           dtype=float)
            for j, i in enumerate(num_idx):
                out[header[i]] = a[:, j]
        for i, h in enumerate(header):
            if h in text_columns:
                out[h] = np.char.strip(np.loadtxt(io.StringIO(text), delimiter=",",
                                                  usecols=[i], dtype=str, ndmin=1))
    except ValueError as e:
        raise Unavailable("table %s could not be read: %s" % (os.path.basename(path),
                                                              str(e).splitlines()[0]))
    return out


def _read_csv_fast(body, header, text_columns):
    """The common case at C speed: text columns (if any) last, every other field a number.
    np.fromstring over the whole body is 3-4x faster than loadtxt on a 250 000-row table.
    Returns None when the table is not of that shape, or when a field does not parse
    (fromstring stops there): the caller's loadtxt then reads it, or names the bad field."""
    import numpy as np

    n_text = len([h for h in header if h in text_columns])
    if any(h in text_columns for h in header[:len(header) - n_text]):
        return None
    if n_text == 1:
        fast = _read_csv_words(body, header)
        if fast is not None:
            return fast
    texts = {}
    if n_text:
        lines = body.decode("utf-8", "replace").split("\n")
        for h in reversed(header[len(header) - n_text:]):
            cut = [ln.rfind(",") for ln in lines]
            if min(cut) < 0:
                return None
            texts[h] = np.char.strip(np.array([ln[c + 1:] for ln, c in zip(lines, cut)]))
            lines = [ln[:c] for ln, c in zip(lines, cut)]
        data = ",".join(lines)
        rows = len(lines)
    else:
        rows = body.count(b"\n") + 1
        data = body.replace(b"\n", b",")
    ncol = len(header) - n_text
    if ncol == 0:
        return None
    a = np.fromstring(data, dtype=float, sep=",")
    if a.size != rows * ncol:
        return None
    a = a.reshape(rows, ncol)
    out = {h: a[:, j] for j, h in enumerate(header[:ncol])}
    out.update(texts)
    return out


# The words of pixels.csv's status column (lidar::shot_status_name); any other word makes the
# reader take the general path.
STATUS_WORDS = ("valid", "no_return", "missing", "bad_value", "truncated", "outside_ephemeris",
                "off_dtm", "not_converged", "outlier_5m", "statistical", "below_threshold")


def _read_csv_words(body, header, words=STATUS_WORDS):
    """A table whose last column is one of a few known words (pixels.csv's status): the words
    become numeric codes by C-speed replaces on the bytes, then the whole body is parsed by
    np.fromstring (splitting 500 000 lines in Python cost about a second). None when another
    word occurs."""
    import numpy as np

    body = body + b"\n"
    rows = body.count(b"\n")
    for code, w in enumerate(words):
        pat = b"," + w.encode() + b"\n"
        if pat in body:
            body = body.replace(pat, b",%d\n" % code)
    a = np.fromstring(body.replace(b"\n", b","), dtype=float, sep=",")
    ncol = len(header)
    if a.size != rows * ncol:
        return None
    a = a.reshape(rows, ncol)
    codes = a[:, -1]
    if not np.all((codes >= 0) & (codes < len(words)) & (codes == np.round(codes))):
        return None
    out = {h: a[:, j] for j, h in enumerate(header[:-1])}
    out[header[-1]] = np.array(words)[codes.astype(int)]
    return out


def need(table, name, *cols):
    for c in cols:
        if c not in table:
            raise Unavailable("%s has no column '%s'" % (name, c))


TABLE_KEYS = {  # the "tables" keys that name a file; the first is the documented one
    "registered": ("registered_csv", "registered"),
}


def table_path(out_dir, scan, key, default_name):
    """The scan's table `key` from its "tables" object (a path relative to the scan's folder
    OUT/scans/<id>/, or to OUT, or absolute), else the default OUT/scans/<id>/<default_name>."""
    scan_dir = os.path.join(out_dir, "scans", str(scan.get("id", "")))
    for k in TABLE_KEYS.get(key, (key,)):
        rel = get(scan, "tables", k)
        if not isinstance(rel, str) or not rel:
            continue
        cands = [rel] if os.path.isabs(rel) else [os.path.join(scan_dir, rel),
                                                  os.path.join(out_dir, rel)]
        for p in cands:
            if os.path.isfile(p):
                return p
    p = os.path.join(scan_dir, default_name)
    return p if os.path.isfile(p) else None


def decimate(n, max_n):
    """Indices of at most max_n of n items: every k-th, k = ceil(n / max_n), from the first
    (deterministic; the tables are in time order, so this is uniform in time)."""
    import numpy as np

    return np.arange(0, n, max(1, -(-n // max_n)))


def robust_limits(*arrays, lo=0.2, hi=99.8, pad=0.08):
    import numpy as np

    v = np.concatenate([np.asarray(a, float).ravel() for a in arrays if a is not None])
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    a, b = np.percentile(v, [lo, hi])
    if b <= a:
        a, b = a - 0.5, b + 0.5
    span = b - a
    return a - pad * span, b + pad * span


def bins_from(scan, json_key, out_dir, table_key, csv_name):
    """Bins {lo, hi, n, median, mean, sd, p05, p95} from report.json, else from the CSV."""
    b = scan.get(json_key)
    if isinstance(b, list) and b:
        return [x for x in b if isinstance(x, dict)], "report.json"
    p = table_path(out_dir, scan, table_key, csv_name)
    if p:
        try:
            t = read_csv(p)
            need(t, csv_name, "lo", "hi", "median")
            keys = [k for k in ("lo", "hi", "n", "median", "mean", "sd", "p05", "p95") if k in t]
            rows = [{k: float(t[k][i]) for k in keys} for i in range(len(t["lo"]))]
            return rows, csv_name
        except Unavailable:
            pass
    return None, None


def computed_bins(x, y, nbins=12):
    import numpy as np

    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 10:
        return []
    # Equal-width bins over the central 99 % of x; bins with fewer than 10 samples are dropped.
    a, b = np.percentile(x, [0.5, 99.5])
    if b <= a:
        a, b = a - 0.5, b + 0.5
    edges = np.linspace(a, b, nbins + 1)
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (x >= lo) & ((x < hi) | (hi == edges[-1]))
        v = y[sel]
        if v.size >= 10:
            rows.append({"lo": lo, "hi": hi, "n": v.size, "median": float(np.median(v)),
                         "mean": float(v.mean()), "sd": float(v.std())})
    return rows


# ----------------------------------------------------------------------------------------------
# Figures.

def mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({
        "font.size": 11, "axes.titlesize": 12.5, "axes.labelsize": 11.5, "legend.fontsize": 10,
        "xtick.labelsize": 10, "ytick.labelsize": 10, "axes.grid": True, "grid.alpha": 0.3,
        "figure.dpi": FIG_DPI, "savefig.dpi": FIG_DPI, "axes.titleweight": "bold",
    })
    return plt


def finish(fig, figures_dir, name, dpi=None):
    """Saves the figure (temporary name, then rename) and returns its PNG bytes."""
    plt = mpl()
    buf = io.BytesIO()
    # Fixed margins (set by each figure), not bbox_inches="tight": "tight" draws the figure
    # twice and measures every text, about a third of a figure's time.
    fig.savefig(buf, format="png", facecolor="white", dpi=dpi or FIG_DPI,
                pil_kwargs={"compress_level": 1})  # zlib 1: a little larger, much less CPU
    plt.close(fig)
    data = buf.getvalue()
    path = os.path.join(figures_dir, name)
    tmp = os.path.join(figures_dir, "." + name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
    return data


def scan_label(scan):
    return "%s (%s)" % (scan.get("id", "?"), scan.get("instrument", "?"))


def time_axis(scan, t):
    import numpy as np

    t0 = num(scan.get("t_start_tdb_s"))
    if t0 is None:
        fin = t[np.isfinite(t)]
        t0 = float(fin.min()) if fin.size else 0.0
    utc = scan.get("utc_start")
    label = "time since start (s)"
    if isinstance(utc, str) and utc:
        label = "time since %s UTC (s)" % utc
    else:
        label = "time since TDB %.3f s (s)" % t0
    return t - t0, label


def legend_proxies(ax):
    """Legend handles of readable size for tiny scatter markers and large bin markers."""
    import matplotlib.collections as mc
    import matplotlib.lines as ml
    import matplotlib.patches as mp

    handles, labels = ax.get_legend_handles_labels()
    out = []
    for h, lab in zip(handles, labels):
        if isinstance(h, mc.PathCollection):
            fc = h.get_facecolor()
            colour = fc[0] if len(fc) else "k"
            out.append(ml.Line2D([], [], ls="", marker="o", ms=6, color=colour[:3], label=lab))
        elif isinstance(h, ml.Line2D) and h.get_marker() not in (None, "", "None"):
            out.append(ml.Line2D([], [], ls=h.get_linestyle(), lw=h.get_linewidth(),
                                 marker=h.get_marker(), ms=6, color=h.get_color(),
                                 mec=h.get_markeredgecolor(), label=lab))
        elif isinstance(h, (mp.Patch, ml.Line2D)):
            out.append(h)
        else:  # errorbar containers and the like
            out.append(ml.Line2D([], [], color="k", marker="_", ms=12, mew=1.4, ls="-", lw=1.4,
                                 label=lab))
    return out


def stats_box(ax, lines):
    ax.text(0.01, 0.98, "\n".join(lines), transform=ax.transAxes, va="top", ha="left",
            fontsize=10.5, family="monospace",
            bbox=dict(boxstyle="round", facecolor="white", alpha=0.85, edgecolor="#999"))


def fig_prefit(ctx, scan):
    import numpy as np

    plt = mpl()
    p = table_path(ctx.out_dir, scan, "prefit", "prefit.csv")
    if not p:
        raise Unavailable("prefit.csv was not written for this scan")
    t = read_csv(p)
    need(t, "prefit.csv", "t_tdb_s", "residual_m")
    tt, tlabel = time_axis(scan, t["t_tdb_s"])
    r = t["residual_m"]
    jump = t.get("jump", np.zeros_like(r))
    jump = np.nan_to_num(jump) > 0.5
    flash = scan.get("kind") == "flash"
    fig, ax = plt.subplots(figsize=(11, 4.2))
    fig.subplots_adjust(left=0.075, right=0.985, top=0.92, bottom=0.23)
    mean = num(get(scan, "prefit", "mean_m"))
    sd = num(get(scan, "prefit", "sd_m"))
    fin = np.isfinite(r)
    if mean is None and fin.any():
        mean = float(np.mean(r[fin]))
    if sd is None and fin.any():
        sd = float(np.std(r[fin]))
    note = ""
    if flash:
        ax.plot(tt, r, "-", color="#7f9fbf", lw=0.6, zorder=1)
        ax.plot(tt[~jump], r[~jump], ".", ms=3, color="#1f4e79", label="frame", zorder=2)
        if jump.any():
            ax.plot(tt[jump], r[jump], "o", ms=4, color=JUMP_COLOUR,
                    label="range-jump frame (%d)" % jump.sum(), zorder=3)
        what = "per frame, un-filtered telemetry channel"
    else:
        idx = decimate(r.size, MAX_SCATTER_POINTS)
        rows = int(t.get("_rows_total", r.size))
        if idx.size < rows:
            note = " (%s of %s rows plotted: every %d-th)" % (
                fmt_int(idx.size), fmt_int(rows), -(-rows // idx.size))
        # plot() markers, not scatter(): one marker drawn many times is ten times faster.
        ax.plot(tt[idx], r[idx], ".", ms=1.2, mew=0, color="#1f4e79", alpha=0.35,
                label="shot")
        what = "per shot"
    if mean is not None:
        ax.axhline(mean, color="k", lw=1.2, label="mean")
        if sd is not None:
            ax.axhspan(mean - sd, mean + sd, color="#f0a000", alpha=0.18, label="mean \u00b1 SD")
    lim = robust_limits(r)
    if lim:
        ax.set_ylim(*lim)
        n_out = int(np.sum(fin & ((r < lim[0]) | (r > lim[1]))))
        if n_out:
            note += " (%d outside the plotted range)" % n_out
    n = num(get(scan, "prefit", "n"))
    lines = ["mean %s m" % fmt(mean, 3), "SD   %s m" % fmt(sd, 3),
             "n    %s" % fmt_int(n if n is not None else int(fin.sum()))]
    stats_box(ax, lines)
    ax.set_xlabel(tlabel)
    ax.set_ylabel("pre-fit residual O\u2212C (m)")
    ax.set_title("%s: pre-fit range residuals, %s" % (scan_label(scan), what))
    ax.legend(handles=legend_proxies(ax), loc="upper center", bbox_to_anchor=(0.5, -0.17),
              ncol=5, frameon=False)
    data = finish(fig, ctx.figures_dir, "%s_prefit.png" % safe_name(scan.get("id")))
    cap = ("Pre-fit (ray-traced O\u2212C) range residuals of %s against time, %s; mean and SD "
           "annotated%s." % (esc(scan_label(scan)), what, esc(note)))
    if flash:
        cap += " Frames with a detected range jump in red."
    return data, "%s: pre-fit residuals against time" % scan_label(scan), cap


def hillshade_background(ax, ctx, scan, png, extent_json, extent_keys, **imshow):
    """Draws a scan's hillshade (png and extent_json: its tables key and default file name; the
    extent's keys in the json, in imshow's order) under ax. Returns (extent or None, a note for
    the caption: why no hillshade is shown, or "")."""
    hs = table_path(ctx.out_dir, scan, *png)
    mp = table_path(ctx.out_dir, scan, *extent_json)
    if not (hs and mp):
        if hs or mp:
            return None, " Hillshade not shown: %s is missing." % (extent_json[1] if hs else png[1])
        return None, " No hillshade was written for this scan."
    try:
        with open(mp) as f:
            m = json.load(f)
        ext = [num(m.get(k)) for k in extent_keys]
        if None in ext:
            raise ValueError("%s lacks an extent key" % extent_json[1])
        import matplotlib.image as mpimg

        img = mpimg.imread(hs)
        if img.ndim == 2:
            ax.imshow(img, cmap="gray", extent=ext, origin="upper", interpolation="bilinear",
                      vmin=0, vmax=1 if img.dtype.kind == "f" else 255, zorder=0, **imshow)
        else:
            ax.imshow(img, extent=ext, origin="upper", interpolation="bilinear", zorder=0,
                      **imshow)
        return ext, ""
    except Exception as ex:  # a bad hillshade loses the background, not the figure
        return None, " Hillshade not shown: %s." % ex


def fig_cloud(ctx, scan):
    import numpy as np

    plt = mpl()
    p = table_path(ctx.out_dir, scan, "registered", "registered.csv")
    if not p:
        raise Unavailable("registered.csv was not written for this scan")
    t = read_csv(p)
    need(t, "registered.csv", "map_e_m", "map_n_m", "point_to_plane_m")
    e, n, d = t["map_e_m"], t["map_n_m"], t["point_to_plane_m"]
    ok = np.isfinite(e) & np.isfinite(n) & np.isfinite(d)
    e, n, d = e[ok], n[ok], d[ok]
    if e.size == 0:
        raise Unavailable("registered.csv has no points")
    vlim = float(np.percentile(np.abs(d), 95)) or 1e-3
    fig, ax = plt.subplots(figsize=(8.6, 7.2))
    fig.subplots_adjust(left=0.1, right=0.97, top=0.9, bottom=0.08)
    ext, note = hillshade_background(ax, ctx, scan, ("hillshade", "hillshade.png"),
                                     ("map", "map.json"),
                                     ("e_min_m", "e_max_m", "n_min_m", "n_max_m"))
    # Show at least 3:4 of the longer side across, so a narrow footprint keeps its context.
    se, sn = max(np.ptp(e), 1.0) * 1.06, max(np.ptp(n), 1.0) * 1.06
    se, sn = max(se, 0.75 * sn), max(sn, 0.75 * se)
    ce, cn = 0.5 * (e.min() + e.max()), 0.5 * (n.min() + n.max())
    xlim, ylim = [ce - se / 2, ce + se / 2], [cn - sn / 2, cn + sn / 2]
    if ext:  # but not beyond the hillshade where the points do not need it
        xlim = [max(xlim[0], min(ext[0], e.min())), min(xlim[1], max(ext[1], e.max()))]
        ylim = [max(ylim[0], min(ext[2], n.min())), min(ylim[1], max(ext[3], n.max()))]
    # The points as an image of CLOUD_CELLS_ACROSS cells across the view: each cell shows the
    # point of largest |distance| in it (as a scatter with the largest on top would), empty
    # cells transparent. One image draws in milliseconds where a coloured scatter of 50 000
    # points took a fifth of a second, and every point read is used.
    cell = (xlim[1] - xlim[0]) / CLOUD_CELLS_ACROSS
    nx, ny = CLOUD_CELLS_ACROSS, max(1, int(math.ceil((ylim[1] - ylim[0]) / cell)))
    ix = np.floor((e - xlim[0]) / cell).astype(np.int64)
    iy = np.floor((n - ylim[0]) / cell).astype(np.int64)
    inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    order = np.argsort(np.abs(d[inside]), kind="stable")[::-1]  # largest |d| first
    cells = (iy[inside] * nx + ix[inside])[order]
    first = np.unique(cells, return_index=True)[1]
    grid = np.full(nx * ny, np.nan)
    grid[cells[first]] = d[inside][order][first]
    cmap = plt.get_cmap("RdBu_r").copy()
    cmap.set_bad(alpha=0.0)
    im = ax.imshow(np.ma.masked_invalid(grid.reshape(ny, nx)), origin="lower", cmap=cmap,
                   vmin=-vlim, vmax=vlim, interpolation="nearest", zorder=1,
                   extent=(xlim[0], xlim[0] + nx * cell, ylim[0], ylim[0] + ny * cell))
    cb = fig.colorbar(im, ax=ax, shrink=0.85, pad=0.02, extend="both")
    cb.set_label("point-to-plane distance (m)")
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    # The figure's height follows the footprint's aspect (fixed margins in inches: no
    # bbox_inches="tight" pass to crop the white space).
    aspect = (ylim[1] - ylim[0]) / max(xlim[1] - xlim[0], 1e-9)
    fig_h = min(max(6.1 * aspect + 1.5, 3.6), 9.5)
    fig.set_size_inches(8.6, fig_h)
    fig.subplots_adjust(left=0.1, right=0.97, top=1 - 0.8 / fig_h, bottom=0.6 / fig_h)
    ax.grid(False)
    ax.set_xlabel("map east (m)")
    ax.set_ylabel("map north (m)")
    med = num(get(scan, "registration", "calibration_icp", "median_abs_point_to_plane_m")
              if scan.get("kind") == "flash" else
              get(scan, "registration", "median_abs_point_to_plane_m"))
    ax.set_title("%s: registered cloud, point-to-plane distance\nmedian |d| %s m, colour "
                 "limits \u00b1%s m (95th percentile)"
                 % (scan_label(scan), fmt(med if med is not None else np.median(np.abs(d)), 3),
                    fmt(vlim, 3)), fontsize=12)
    data = finish(fig, ctx.figures_dir, "%s_cloud.png" % safe_name(scan.get("id")),
                  dpi=CLOUD_DPI)
    plotted = " Drawn as %d \u00d7 %d cells of %s m, each showing its point of largest " \
        "|distance|, from %s points" % (nx, ny, fmt(cell, 3), fmt_int(ok.sum()))
    step = int(t.get("_step", 1))
    plotted += (" (every %d-th of the table's %s rows)." % (step, fmt_int(t.get("_rows_total")))
                if step > 1 else ".")
    which = (" after the calibration ICP (its pixels re-projected at the ICP's bias and "
             "boresight; distances to the tangent planes of the target samples under them)"
             if scan.get("kind") == "flash" else " after the rigid ICP")
    cap = ("Registered point cloud of %s%s%s (north up), coloured by the signed point-to-plane "
           "distance to the DTM; colour limits are symmetric at the 95th percentile of "
           "|distance|.%s%s" % (esc(scan_label(scan)), which,
                                " over the DTM hillshade" if ext else "",
                                esc(plotted), esc(note)))
    return data, "%s: registered cloud coloured by point-to-plane distance" % scan_label(scan), cap


def residual_samples(ctx, scan):
    """Per-sample residuals for the intensity/range figures: valid pixels (flash, post-fit
    residual when written) or used shots (scanning, pre-fit residual)."""
    import numpy as np

    if scan.get("kind") == "flash":
        p = table_path(ctx.out_dir, scan, "pixels", "pixels.csv")
        if not p:
            raise Unavailable("pixels.csv was not written for this scan")
        t = read_csv(p, text_columns=("status",))
        need(t, "pixels.csv", "intensity_dn", "range_m")
        res = None
        which = ""
        for col, w in (("postfit_residual_m", "post-fit"), ("prefit_residual_m", "pre-fit")):
            if col in t and np.isfinite(t[col]).any():
                res, which = t[col], w
                break
        if res is None:
            raise Unavailable("pixels.csv has no residual values")
        jump = np.nan_to_num(t.get("jump", np.zeros_like(res))) > 0.5
        note = ""
        pre = t.get("prefit_residual_m")
        if which == "post-fit" and pre is not None:
            # Jump frames are left out of the fit, so their pixels have no post-fit residual:
            # show them as pre-fit residuals moved by the median pre-fit - post-fit offset, so
            # that the jump itself stays visible (the paper's Fig. 12).
            both = np.isfinite(res) & np.isfinite(pre)
            fill = ~np.isfinite(res) & np.isfinite(pre) & jump
            if both.any() and fill.any():
                res = res.copy()
                offset = float(np.median(pre[both] - res[both]))
                res[fill] = pre[fill] - offset
                note = (" Range-jump frames have no post-fit residual: their pixels show the "
                        "pre-fit residual minus the median pre-fit \u2212 post-fit offset "
                        "(%s m)." % fmt(offset, 3))
        valid = np.isfinite(res)
        if "status" in t and t["status"].size:
            valid &= t["status"] == "valid"
        rng = surface_range(t["range_m"], pre)
        return dict(res=res[valid], inten=t["intensity_dn"][valid], rng=rng[valid],
                    jump=jump[valid], which=which, what="valid pixels", unit="pixels",
                    n_excluded=int((~valid).sum()), note=note, step=int(t["_step"]),
                    rows_total=int(t["_rows_total"]))
    p = table_path(ctx.out_dir, scan, "prefit", "prefit.csv")
    if not p:
        raise Unavailable("prefit.csv was not written for this scan")
    t = read_csv(p)
    need(t, "prefit.csv", "residual_m", "intensity_dn", "range_m")
    pre = t["residual_m"]
    # residual_m is O - C with the a-priori trajectory; residual_corrected_m with the fitted
    # trajectory correction, which is what the scan's bins (range_bins.csv) are of. Plot the
    # corrected residuals so that points and bin medians are of the same quantity.
    res, which, note = pre, "a-priori pre-fit", ""
    corr = t.get("residual_corrected_m")
    if corr is not None and np.isfinite(corr).any():
        res, which = corr, "trajectory-corrected"
        note = (" Residuals with the fitted trajectory correction (prefit.csv "
                "residual_corrected_m), the quantity the bins are of.")
    ok = np.isfinite(res)
    jump = np.nan_to_num(t.get("jump", np.zeros_like(res))) > 0.5
    rng = surface_range(t["range_m"], pre)
    return dict(res=res[ok], inten=t["intensity_dn"][ok], rng=rng[ok], jump=jump[ok],
                which=which, what="used shots", unit="shots", n_excluded=0, note=note,
                step=int(t["_step"]), rows_total=int(t["_rows_total"]))


def surface_range(observed_m, prefit_residual_m):
    """The ray-traced range to the surface: observed range minus its pre-fit O - C (plotting
    residuals against the observed range would put the noise on both axes); the observed range
    where no pre-fit residual exists."""
    import numpy as np

    if prefit_residual_m is None:
        return observed_m
    computed = observed_m - prefit_residual_m
    return np.where(np.isfinite(computed), computed, observed_m)


def usable_bins(bins):
    return sum(1 for b in bins or [] if num(b.get("median")) is not None
               and num(b.get("lo")) is not None and num(b.get("hi")) is not None
               and (num(b.get("n")) is None or num(b.get("n")) > 0))


def fig_vs(ctx, scan, samples, axis):
    import numpy as np

    plt = mpl()
    if axis == "intensity":
        x_all, xlabel = samples["inten"], "intensity (DN)"
        bins, src = bins_from(scan, "residuals_vs_intensity", ctx.out_dir, "intensity_bins",
                              "intensity_bins.csv")
        fig_no, short = "Fig. 12", "intensity"
    else:
        x_all, xlabel = samples["rng"], "ray-traced range to the surface (m)"
        bins, src = bins_from(scan, "residuals_vs_range", ctx.out_dir, "range_bins",
                              "range_bins.csv")
        fig_no, short = "Fig. 13", "range"
    y_all = samples["res"]
    j_all = samples["jump"]
    ok = np.isfinite(x_all) & np.isfinite(y_all)
    x, y, j = x_all[ok], y_all[ok], j_all[ok]
    if x.size == 0:
        raise Unavailable("no %s with a finite residual and %s" % (samples["what"], short))
    if usable_bins(bins) < 4:  # too coarse to show a trend: finer bins of the same samples
        coarse = " (%s has %d usable bins)" % (src, usable_bins(bins)) if bins else ""
        bins = computed_bins(x[~j], y[~j])
        src = "computed here from the samples read (range-jump frames left out)" + coarse
    idx = decimate(x.size, MAX_SCATTER_POINTS)
    xs, ys, js = x[idx], y[idx], j[idx]
    fig, ax = plt.subplots(figsize=(10, 4.6))
    fig.subplots_adjust(left=0.08, right=0.985, top=0.925, bottom=0.22)
    ax.plot(xs[~js], ys[~js], ".", ms=1.6, mew=0, color="#555555", alpha=0.25,
            label=samples["what"])
    if js.any():
        ax.plot(xs[js], ys[js], ".", ms=2.4, mew=0, color=JUMP_COLOUR, alpha=0.6,
                label="%s in range-jump frames" % samples["unit"])
    note = ""
    if bins:
        mids, med, sd = [], [], []
        moved = 0
        x_lo, x_hi = float(x.min()), float(x.max())
        for b in bins:
            lo, hi, m = num(b.get("lo")), num(b.get("hi")), num(b.get("median"))
            if lo is None or hi is None or m is None:
                continue
            # A bin is drawn where its samples are (their median x), not at its nominal centre:
            # e.g. intensities clip at 1400 DN, so the 1400-1500 DN bin's samples are all at
            # 1400. Without samples in the table, the centre clipped to the data's range.
            inside = x[(x >= lo) & (x < hi)]
            if inside.size == 0:
                inside = x[(x >= lo) & (x <= hi)]
            xm = float(np.median(inside)) if inside.size else min(max(0.5 * (lo + hi), x_lo), x_hi)
            if abs(xm - 0.5 * (lo + hi)) > 0.05 * (hi - lo):
                moved += 1
            mids.append(xm)
            med.append(m)
            s = num(b.get("sd"))
            sd.append(s if s is not None else float("nan"))
        if mids:
            mids, med, sd = np.array(mids), np.array(med), np.array(sd)
            ax.plot(mids, med, "o-", color="#f0a000", mec="k", lw=2, ms=6, label="bin median",
                    zorder=5)
            ax.errorbar(mids, med, yerr=sd, fmt="none", ecolor="k", elinewidth=1.4, capsize=4,
                        zorder=4, label="\u00b1 SD")
        note = (" Bins %s." if src.startswith("computed") else " Bins from %s.") % src
        note += (" Each bin median is drawn at the median %s of the bin's samples, not at the "
                 "bin's centre (%d of the bins by more than 5 %% of their width, e.g. where the "
                 "data clip)." % (short, moved) if moved else
                 " Each bin median is drawn at the median %s of its samples." % short)
    lim = robust_limits(y)
    if lim:
        ax.set_ylim(*lim)
        n_out = int(np.sum((y < lim[0]) | (y > lim[1])))
        if n_out:
            note += " %s samples outside the plotted range." % fmt_int(n_out)
    if idx.size < x.size or samples.get("step", 1) > 1:
        note += (" %s of the %s table rows plotted (an evenly spaced, deterministic subset: "
                 "every k-th row)." % (fmt_int(idx.size),
                                       fmt_int(samples.get("rows_total", x.size))))
    note += samples.get("note", "")
    if samples["n_excluded"]:
        note += (" %s of the rows read have another status (outlier_5m, statistical, ...) "
                 "and are left out." % fmt_int(samples["n_excluded"]))
    ax.set_xlabel(xlabel)
    ax.set_ylabel("%s residual (m)" % samples["which"])
    ax.set_title("%s: %s residuals against %s" % (scan_label(scan), samples["which"], short))
    ax.legend(handles=legend_proxies(ax), loc="upper center", bbox_to_anchor=(0.5, -0.15),
              ncol=5, frameon=False)
    data = finish(fig, ctx.figures_dir, "%s_%s.png" % (safe_name(scan.get("id")), short))
    cap = ("%s residuals of the %s of %s against %s (cf. the paper's %s), bin medians with "
           "\u00b1 1 SD.%s" % (samples["which"].capitalize(), samples["what"],
                               esc(scan_label(scan)), xlabel, fig_no, esc(note)))
    if scan.get("kind") == "flash":
        cap += " Pixels of frames with a detected range jump in red."
    return data, "%s: residuals against %s" % (scan_label(scan), short), cap


# ----------------------------------------------------------------------------------------------
# Savitzky-Golay detrending, in numpy, as registration/savitzky_golay.hpp does it
# (sg_detrended_sd): so that the plotted detrended series is the one precision.sg_sd_m is of.

SG_WINDOW = 51  # samples per local cubic fit (the paper's Table 3; report.json sg_window)
SG_ORDER = 3
SG_MAX_GAP_FACTOR = 3.0  # a step above this times the median step splits the series


def sg_baseline(t, y, exclude, window=SG_WINDOW, order=SG_ORDER,
                max_gap_factor=SG_MAX_GAP_FACTOR):
    """The Savitzky-Golay baseline on the actual time axis: in each segment (split at data gaps),
    sample k gets the value at t_k of the least-squares polynomial of degree `order` through the
    `window` non-excluded samples nearest to k in index (clamped at the segment's ends); a
    segment with m < window non-excluded samples gets one polynomial of degree min(order, m-1).
    Excluded samples (jump frames) are left out of the fits and still get a value. Returns the
    baseline (NaN without data) and a mask of the samples whose SD counts (data, not excluded,
    in a segment with at least `window` non-excluded samples)."""
    import numpy as np

    t = np.asarray(t, float)
    y = np.asarray(y, float)
    exclude = np.asarray(exclude, bool)
    base = np.full(y.shape, np.nan)
    counts = np.zeros(y.shape, bool)
    data = np.flatnonzero(np.isfinite(t) & np.isfinite(y))
    if data.size == 0:
        return base, counts
    steps = np.diff(t[data])
    pos = steps[steps > 0]
    med = float(np.median(pos)) if pos.size else 0.0
    cuts = np.flatnonzero(steps > max_gap_factor * med) + 1 if med > 0 else np.array([], int)
    for seg in np.split(data, cuts):
        fit_idx = seg[~exclude[seg]]
        m = fit_idx.size
        if m == 0:
            continue
        if m < window:
            deg = min(order, m - 1)
            tc = t[fit_idx].mean()
            h = max(float(np.ptp(t[fit_idx])), 1e-12)
            coef = np.polyfit((t[fit_idx] - tc) / h, y[fit_idx], deg)
            base[seg] = np.polyval(coef, (t[seg] - tc) / h)
            continue
        # Window start for every sample of the segment, by its place among the fitted ones.
        place = np.searchsorted(fit_idx, seg)
        start = np.clip(place - window // 2, 0, m - window)
        win = fit_idx[start[:, None] + np.arange(window)[None, :]]  # (n, window) sample indices
        dt = t[win] - t[seg][:, None]
        h = np.maximum(np.ptp(t[win], axis=1), 1e-12)[:, None]
        u = dt / h
        cols = [np.ones_like(u)]
        for _ in range(order):
            cols.append(cols[-1] * u)
        A = np.stack(cols, axis=-1)  # (n, window, order + 1)
        # Least squares per window by its normal equations (A scaled to [-1, 1]: well
        # conditioned for a cubic); lstsq by SVD where they are singular (repeated epochs).
        At = A.transpose(0, 2, 1)
        AtA = At @ A
        Aty = (At @ y[win][:, :, None])[:, :, 0]
        try:
            coef = np.linalg.solve(AtA, Aty[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            coef = (np.linalg.pinv(A) @ y[win][:, :, None])[:, :, 0]
        base[seg] = coef[:, 0]  # the polynomial at t_k (dt = 0)
        counts[seg] = ~exclude[seg]
    return base, counts


_SG_CACHE = {}


def sg_detrended(scan, t):
    """prefit.csv of a flash scan -> (residual, baseline, detrended, counted, jump, window,
    order); computed once per scan (two figures use it)."""
    key = str(scan.get("id"))
    if key not in _SG_CACHE:
        _SG_CACHE.clear()
        _SG_CACHE[key] = _sg_detrended(scan, t)
    return _SG_CACHE[key]


def _sg_detrended(scan, t):
    import numpy as np

    r = t["residual_m"]
    jump = np.nan_to_num(t.get("jump", np.zeros_like(r))) > 0.5
    window = int(num(get(scan, "precision", "sg_window")) or SG_WINDOW)
    order = int(num(get(scan, "precision", "sg_order")) or SG_ORDER)
    base, counted = sg_baseline(t["t_tdb_s"], r, jump, window, order)
    return r, base, r - base, counted, jump, window, order


def gaussian_curve(ax, mean, sd, n, bin_w, lim, **kw):
    import numpy as np

    xs = np.linspace(lim[0], lim[1], 400)
    ax.plot(xs, n * bin_w / (sd * math.sqrt(2 * math.pi)) * np.exp(-0.5 * ((xs - mean) / sd) ** 2),
            **kw)


def fig_sg(ctx, scan):
    """Flash scans: the pre-fit residual series with its SG smoothing, and the detrended series
    whose SD is precision.sg_sd_m."""
    import numpy as np

    plt = mpl()
    if scan.get("kind") != "flash":
        raise Unavailable("only flash scans have a per-frame series")
    p = table_path(ctx.out_dir, scan, "prefit", "prefit.csv")
    if not p:
        raise Unavailable("prefit.csv was not written for this scan")
    t = read_csv(p)
    need(t, "prefit.csv", "t_tdb_s", "residual_m")
    r, base, det, counted, jump, window, order = sg_detrended(scan, t)
    if counted.sum() < 2:
        raise Unavailable("fewer than 2 frames with a residual outside jump frames")
    tt, tlabel = time_axis(scan, t["t_tdb_s"])
    sd_here = float(np.std(det[counted]))
    sg_rep = num(get(scan, "precision", "sg_sd_m"))
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 5.6), sharex=True,
                                 gridspec_kw=dict(height_ratios=[1, 1], hspace=0.08))
    fig.subplots_adjust(left=0.075, right=0.985, top=0.935, bottom=0.1)
    a1.plot(tt[~jump], r[~jump], ".", ms=2.5, color="#1f4e79", label="pre-fit residual")
    if jump.any():
        a1.plot(tt[jump], r[jump], "o", ms=3, color=JUMP_COLOUR,
                label="range-jump frame (%d, left out)" % int(jump.sum()))
    a1.plot(tt, base, "-", color="#f0a000", lw=1.6, label="SG smoothing (%d-point, order %d)"
            % (window, order))
    lim = robust_limits(r)
    if lim:
        a1.set_ylim(*lim)
    a1.set_ylabel("pre-fit O\u2212C (m)")
    a1.legend(loc="upper right", fontsize=9, ncol=3, handles=legend_proxies(a1))
    a2.plot(tt[counted], det[counted], ".", ms=2.5, color="#333333", label="detrended")
    sd_band = sg_rep if sg_rep is not None else sd_here
    a2.axhspan(-sd_band, sd_band, color="#2ca02c", alpha=0.15, label="\u00b1 sg_sd")
    a2.axhline(0, color="k", lw=0.8)
    lim = robust_limits(det[counted])
    if lim:
        a2.set_ylim(*lim)
    a2.set_ylabel("detrended (m)")
    a2.set_xlabel(tlabel)
    stats_box(a2, ["SD here        %s m" % fmt(sd_here, 3),
                   "sg_sd (report) %s m" % fmt(sg_rep, 3),
                   "frames         %s" % fmt_int(int(counted.sum()))])
    a1.set_title("%s: Savitzky-Golay detrended pre-fit residuals" % scan_label(scan))
    data = finish(fig, ctx.figures_dir, "%s_sg.png" % safe_name(scan.get("id")))
    cap = ("Top: the pre-fit residual of each frame of %s (un-filtered telemetry channel, "
           "prefit.csv residual_m) and its Savitzky-Golay smoothing (%d points, order %d, "
           "least squares on the actual time axis, range-jump frames left out of the fits). "
           "Bottom: residual minus smoothing, jump frames excluded; its SD here is %s m "
           "against the pipeline's precision.sg_sd_m %s m (the paper's Table 3)."
           % (esc(scan_label(scan)), window, order, fmt(sd_here, 3), fmt(sg_rep, 3)))
    return data, "%s: SG-detrended residual series" % scan_label(scan), cap


def fig_hist(ctx, scan, samples):
    """Flash scans: histograms of the detrended frame residuals with a Gaussian of the reported
    sg_sd_m, and of the pixels' post-fit residuals with a Gaussian of their robust SD."""
    import numpy as np

    plt = mpl()
    if scan.get("kind") != "flash":
        raise Unavailable("only flash scans have the per-frame series")
    p = table_path(ctx.out_dir, scan, "prefit", "prefit.csv")
    if not p:
        raise Unavailable("prefit.csv was not written for this scan")
    t = read_csv(p)
    need(t, "prefit.csv", "t_tdb_s", "residual_m")
    _, _, det, counted, _, _, _ = sg_detrended(scan, t)
    d = det[counted]
    if d.size < 10:
        raise Unavailable("fewer than 10 detrended frame residuals")
    sg_rep = num(get(scan, "precision", "sg_sd_m"))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    fig.subplots_adjust(left=0.07, right=0.985, top=0.84, bottom=0.13, wspace=0.22)
    ax = axes[0]
    lim = robust_limits(d, lo=0.1, hi=99.9, pad=0.15)
    nb = int(np.clip(np.sqrt(d.size) * 1.5, 20, 80))
    # np.histogram + one stairs artist: ax.hist draws one patch per bin, several times slower.
    h, edges = np.histogram(d, bins=nb, range=lim)
    ax.stairs(h, edges, fill=True, color="#9bb7d4", label="detrended frames (%s)" % fmt_int(d.size))
    ax.stairs(h, edges, color="#1f4e79", lw=0.8)
    w = edges[1] - edges[0]
    if sg_rep:
        gaussian_curve(ax, float(d.mean()), sg_rep, d.size, w, lim, color="#d62728", lw=1.8,
                       label="Gaussian, \u03c3 = sg_sd %s m" % fmt(sg_rep, 3))
    ax.set_xlabel("detrended pre-fit residual (m)")
    ax.set_ylabel("frames per bin")
    ax.set_title("frame channel, SG-detrended", fontsize=11.5)
    ax.legend(loc="upper right", fontsize=9)
    ax = axes[1]
    note = ""
    if samples is None or samples.get("which") != "post-fit":
        ax.text(0.5, 0.5, "no post-fit pixel residuals\n(pixels.csv missing or empty)",
                ha="center", va="center", transform=ax.transAxes)
        note = " No post-fit pixel residuals in pixels.csv."
        ax.set_axis_off()
    else:
        res = samples["res"][~samples["jump"]]
        res = res[np.isfinite(res)]
        med = float(np.median(res))
        rsd = float(1.4826 * np.median(np.abs(res - med)))
        lim = (med - 5 * rsd, med + 5 * rsd) if rsd > 0 else robust_limits(res)
        h, edges = np.histogram(res, bins=80, range=lim)
        ax.stairs(h, edges, fill=True, color="#c9c9c9",
                  label="valid pixels (%s)" % fmt_int(res.size))
        ax.stairs(h, edges, color="#555555", lw=0.8)
        w = edges[1] - edges[0]
        if rsd > 0:
            gaussian_curve(ax, med, rsd, res.size, w, lim, color="#d62728", lw=1.8,
                           label="Gaussian, robust \u03c3 %s m" % fmt(rsd, 3))
        n_out = int(np.sum((res < lim[0]) | (res > lim[1])))
        ax.set_yscale("log")
        ax.set_ylim(bottom=0.8)
        # No minor ticks: a log axis makes dozens, each several artists, for little use.
        import matplotlib.ticker as mticker

        ax.yaxis.set_minor_locator(mticker.NullLocator())
        ax.set_xlabel("post-fit pixel residual (m)")
        ax.set_ylabel("pixels per bin (log)")
        ax.set_title("pixels, post-fit (SD %s m)" % fmt(float(np.std(res)), 3), fontsize=11.5)
        ax.legend(loc="upper right", fontsize=9)
        note = (" Right: post-fit residuals of the valid pixels outside jump frames (pixels.csv), "
                "log scale, with a Gaussian of their robust SD (1.4826 \u00d7 median absolute "
                "deviation) %s m; the plain SD %s m includes the tails; %s pixels beyond "
                "\u00b1 5 robust \u03c3 are not drawn."
                % (fmt(rsd, 3), fmt(float(np.std(res)), 3), fmt_int(n_out)))
    fig.suptitle("%s: residual histograms with the fitted noise" % scan_label(scan),
                 fontsize=12.5, fontweight="bold")
    data = finish(fig, ctx.figures_dir, "%s_hist.png" % safe_name(scan.get("id")))
    cap = ("Left: histogram of the SG-detrended frame residuals of %s (the series whose SD is "
           "precision.sg_sd_m), with a Gaussian of the reported sg_sd_m %s m about their mean."
           "%s" % (esc(scan_label(scan)), fmt(sg_rep, 3), esc(note)))
    return data, "%s: residual histograms with the fitted noise" % scan_label(scan), cap


def fig_trajectory(ctx):
    """The trajectory correction OLA measured, scan by scan, against time."""
    import numpy as np

    plt = mpl()
    pts = []
    for s in ctx.scans:
        c = s.get("calibration")
        tc = get(c, "trajectory_correction_m")
        if not isinstance(tc, list):
            continue
        t = num(get(c, "trajectory_correction_epoch_tdb_s"))
        if t is None:
            a, b = num(s.get("t_start_tdb_s")), num(s.get("t_end_tdb_s"))
            t = 0.5 * (a + b) if a is not None and b is not None else a
        if t is None:
            continue
        pts.append((t, s, vec(tc, 3), vec(get(c, "trajectory_correction_sigma_m"), 3)))
    if not pts:
        raise Unavailable("no scan reports calibration.trajectory_correction_m")
    pts.sort(key=lambda p: p[0])
    t0 = pts[0][0]
    start = pts[0][1].get("utc_start")
    span_h = (pts[-1][0] - t0) / 3600.0
    scale, unit = (1.0 / 3600.0, "h") if span_h > 2 else (1.0 / 60.0, "min")
    x = np.array([(p[0] - t0) * scale for p in pts])
    fig, ax = plt.subplots(figsize=(11, 4.4))
    fig.subplots_adjust(left=0.08, right=0.985, top=0.92, bottom=0.21)
    off = 0.012 * max(float(np.ptp(x)), 1e-9)
    frame = get(pts[0][1], "calibration", "trajectory_correction_frame")
    for k, (lab, col) in enumerate(zip(("x", "y", "z"), ("#1f77b4", "#d62728", "#2ca02c"))):
        v = np.array([np.nan if p[2][k] is None else p[2][k] for p in pts])
        e = np.array([0.0 if p[3][k] is None else p[3][k] for p in pts])
        ax.errorbar(x + (k - 1) * off, v, yerr=e, fmt="o-", ms=5, capsize=3, color=col, lw=1,
                    label="%s component" % lab)
    for xi, p in zip(x, pts):
        ax.annotate(str(p[1].get("id")), (xi, 0.0), xycoords=("data", "axes fraction"),
                    xytext=(0, 3), textcoords="offset points", ha="center", va="bottom",
                    fontsize=8, rotation=90, color="#555")
    ax.axhline(0, color="#888", lw=0.8)
    ax.set_xlabel("time since %s (%s)" % ("%s UTC" % start if isinstance(start, str) else
                                          "the first OLA scan", unit))
    ax.set_ylabel("trajectory correction (m)")
    ax.set_title("Trajectory correction measured by OLA over the campaign%s"
                 % (" (%s frame)" % frame if isinstance(frame, str) else ""))
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, fontsize=9,
              frameon=False)
    data = finish(fig, ctx.figures_dir, "trajectory.png")
    cap = ("The trajectory (position) correction fitted to each OLA scan, per component "
           "\u00b1 1\u03c3 (calibration.trajectory_correction_m and _sigma_m), at the "
           "correction's epoch (the scan's mid-time where not written), for %d scans. The "
           "flash scans use the corrections of the OLA scans around them." % len(pts))
    return data, "Trajectory correction of the OLA scans against time", cap


CAMPAIGN_SAMPLES_PER_SCAN = 100000  # every k-th sample of a scan goes into the campaign figure


def campaign_samples(scan, samples):
    """What a scan contributes to the campaign-wide residual-against-range figure: every k-th of
    its samples (k = ceil(n / CAMPAIGN_SAMPLES_PER_SCAN), deterministic), as float32."""
    import numpy as np

    if samples is None:
        return None
    ok = np.isfinite(samples["rng"]) & np.isfinite(samples["res"]) & ~samples["jump"]
    x, y = samples["rng"][ok], samples["res"][ok]
    k = max(1, -(-x.size // CAMPAIGN_SAMPLES_PER_SCAN))
    return dict(instrument=scan.get("instrument"), kind=scan.get("kind"), id=scan.get("id"),
                which=samples["which"], n=int(x.size), k=k,
                rng=x[::k].astype(np.float32), res=y[::k].astype(np.float32))


def fig_campaign_range(ctx, contributions):
    """Residual against range over all scans of each instrument: a 2-D histogram (log counts)
    with bin medians +- SD over the whole campaign."""
    import numpy as np

    plt = mpl()
    by_inst = {}
    for c in contributions:
        if c is not None and c["rng"].size:
            by_inst.setdefault(c["instrument"], []).append(c)
    if not by_inst:
        raise Unavailable("no scan has residual samples")
    names = [n for n in instrument_order(ctx) if n in by_inst]
    fig, axes = plt.subplots(1, len(names), figsize=(4.6 * len(names) + 1, 4.6), squeeze=False)
    fig.subplots_adjust(left=0.06, right=0.985, top=0.85, bottom=0.12, wspace=0.3)
    lines = []
    for ax, name in zip(axes[0], names):
        cs = by_inst[name]
        x = np.concatenate([c["rng"] for c in cs]).astype(float)
        y = np.concatenate([c["res"] for c in cs]).astype(float)
        ylim = robust_limits(y, lo=0.5, hi=99.5, pad=0.1)
        xlim = robust_limits(x, lo=0.0, hi=100.0, pad=0.03)
        H, xe, ye = np.histogram2d(x, y, bins=(120, 90), range=(xlim, ylim))
        ax.imshow(np.log10(H.T + 1), origin="lower", aspect="auto", cmap="Greys",
                  extent=(xe[0], xe[-1], ye[0], ye[-1]), interpolation="nearest")
        bins = computed_bins(x, y, nbins=12)
        if bins:
            xm = []
            for b in bins:
                sel = (x >= b["lo"]) & (x <= b["hi"])
                xm.append(float(np.median(x[sel])))
            ax.errorbar(xm, [b["median"] for b in bins], yerr=[b["sd"] for b in bins],
                        fmt="o-", color="#f0a000", mec="k", ecolor="k", capsize=3, lw=1.8,
                        label="bin median \u00b1 SD")
        ax.grid(True, alpha=0.3)
        which = sorted({c["which"] for c in cs})
        ax.set_title("%s: %d scan%s" % (name, len(cs), "" if len(cs) == 1 else "s"),
                     fontsize=11.5)
        ax.set_xlabel("ray-traced range to the surface (m)")
        ax.set_ylabel("%s residual (m)" % " / ".join(which))
        ax.legend(loc="upper right", fontsize=9)
        lines.append("%s: %s residuals, %s samples from %d scan%s, %s of them used"
                     % (name, " / ".join(which), fmt_int(sum(c["n"] for c in cs)), len(cs),
                        "" if len(cs) == 1 else "s", fmt_int(x.size)))
    fig.suptitle("Residual against range over the campaign, by instrument", fontsize=12.5,
                 fontweight="bold")
    data = finish(fig, ctx.figures_dir, "campaign_range.png")
    cap = ("Residual against the ray-traced range over all scans of each instrument together "
           "(a single flash scan spans well under a metre of range; the campaign spans the "
           "range the trend is about): grey, the number of samples per cell (log scale); "
           "orange, medians \u00b1 1 SD of 12 equal-width range bins (central 99 %%, bins "
           "with at least 10 samples), drawn at the median range of their samples. Flash: "
           "valid pixels, post-fit; OLA: used shots, trajectory-corrected; range-jump frames "
           "left out. A scan of n samples contributes every k-th of them, k = ceil(n / %s) "
           "(deterministic). %s." % (fmt_int(CAMPAIGN_SAMPLES_PER_SCAN), esc("; ".join(lines))))
    return data, "Residual against range, all scans of each instrument", cap


def fig_comparison(ctx):
    plt = mpl()
    scans = ctx.scans
    insts = instrument_order(ctx)
    if not scans:
        raise Unavailable("the report lists no scans")
    colours = {n: INSTRUMENT_COLOURS[i % len(INSTRUMENT_COLOURS)] for i, n in enumerate(insts)}
    xs, labels, groups = [], [], {}
    x = 0
    by_inst = {}
    for name in insts:
        mine = [s for s in scans if s.get("instrument") == name]
        if not mine:
            continue
        start = x
        for s in mine:
            xs.append((x, s))
            lab = str(s.get("id", "?"))
            if s.get("status") != "ok":
                lab += "\n(%s)" % s.get("status", "?")
            labels.append((x, lab))
            x += 1
        groups[name] = (start, x - 1)
        by_inst[name] = mine
        x += 0.8
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.8))
    fig.subplots_adjust(left=0.06, right=0.99, top=0.8, bottom=0.2, wspace=0.3)
    quantities = [("range bias (m)", lambda c: (num(get(c, "range_bias_m")),
                                                num(get(c, "range_bias_sigma_m")))),
                  ("boresight dx (mdeg)", lambda c: (vec(get(c, "boresight_mdeg"), 2)[0],
                                                     vec(get(c, "boresight_sigma_mdeg"), 2)[0])),
                  ("boresight dy (mdeg)", lambda c: (vec(get(c, "boresight_mdeg"), 2)[1],
                                                     vec(get(c, "boresight_sigma_mdeg"), 2)[1]))]
    inst_rows = {str(get(i, "name")): i for i in ctx.instruments if isinstance(i, dict)}
    truth = ctx.truth_instruments
    for k, (ax, (qlabel, pick)) in enumerate(zip(axes, quantities)):
        for name, (a, b) in groups.items():
            iv, isg = pick(inst_rows.get(name))
            if iv is not None and is_reference_instrument(ctx, name):
                ax.hlines(iv, a - 0.35, b + 0.35, color=colours[name], lw=1.0, ls=":", zorder=2)
            elif iv is not None:
                ax.hlines(iv, a - 0.35, b + 0.35, color=colours[name], lw=1.5, zorder=2)
                if isg is not None and isg > 0:
                    ax.fill_between([a - 0.35, b + 0.35], iv - isg, iv + isg,
                                    color=colours[name], alpha=0.15, lw=0, zorder=1)
            tv = truth_value(truth.get(name), k)
            if tv is not None:
                ax.hlines(tv, a - 0.4, b + 0.4, color="k", lw=1.2, linestyles="--", zorder=3,
                          label="truth" if name == next(iter(groups)) else None)
        for xi, s in xs:
            v, sg = pick(s.get("calibration"))
            if v is None:
                continue
            if is_reference_scan(ctx, s):  # a-priori value, not an estimate: open marker
                ax.plot([xi], [v], "o", ms=6, mfc="white", mec=colours[s.get("instrument")],
                        mew=1.5, zorder=4)
                continue
            ax.errorbar([xi], [v], yerr=[sg if sg is not None else 0.0], fmt="o", ms=6,
                        color=colours[s.get("instrument")], capsize=4, elinewidth=1.5, zorder=4)
        ax.set_xticks([p for p, _ in labels])
        ax.set_xticklabels([l for _, l in labels], rotation=40, ha="right", fontsize=9.5)
        ax.set_ylabel(qlabel)
        ax.set_title(qlabel.split(" (")[0])
        ax.axhline(0, color="#888", lw=0.8, zorder=0)
    handles = [plt.Line2D([], [], color=colours[n], marker="o", mfc="white", ls=":", lw=1.0,
                          label="%s: reference (a priori)" % n)
               if is_reference_instrument(ctx, n) else
               plt.Line2D([], [], color=colours[n], marker="o", lw=1.5, label=n) for n in groups]
    if truth:
        handles.append(plt.Line2D([], [], color="k", ls="--", label="truth"))
    fig.suptitle("Per-scan calibration by instrument (points \u00b1 1\u03c3; line and band: "
                 "instrument estimate \u00b1 1\u03c3)", y=0.995, fontsize=12.5, fontweight="bold")
    fig.legend(handles=handles, loc="upper center", ncol=len(handles), frameon=False,
               bbox_to_anchor=(0.5, 0.955))
    data = finish(fig, ctx.figures_dir, "comparison.png")
    cap = ("Range bias and the two boresight angles per scan with 1\u03c3 error bars, grouped by "
           "instrument; the horizontal line and band are the instrument's combined estimate "
           "\u00b1 1\u03c3. Open markers: the reference instrument's a-priori values, which "
           "are not estimated (no error bar).")
    if truth:
        cap += " Dashed: the simulator's truth."
    return data, "GNC-1, GNC-2 and OLA side by side: range bias and boresight per scan", cap


def truth_value(t, k):
    """Truth of quantity k (0 bias, 1 dx, 2 dy) from a truth_comparison instrument entry."""
    if not isinstance(t, dict):
        return None
    if k == 0:
        v = t.get("range_bias_m")
        return num(v.get("truth")) if isinstance(v, dict) else None
    v = t.get("boresight_mdeg")
    return vec(v.get("truth"), 2)[k - 1] if isinstance(v, dict) else None


def instrument_order(ctx):
    names = []
    for i in ctx.instruments:
        n = get(i, "name")
        if isinstance(n, str) and n not in names:
            names.append(n)
    for s in ctx.scans:
        n = s.get("instrument")
        if isinstance(n, str) and n not in names:
            names.append(n)
    # Flash instruments first, in name order, then the scanning reference.
    kind = {}
    for s in ctx.scans:
        kind.setdefault(s.get("instrument"), s.get("kind"))
    return sorted(names, key=lambda n: (kind.get(n) == "scanning", n))


# ----------------------------------------------------------------------------------------------
# HTML.

CSS = """
*{box-sizing:border-box}
body{font-family:"DejaVu Sans",Helvetica,Arial,sans-serif;color:#1a1a1a;margin:0;
 background:#f4f5f7;line-height:1.4;font-size:15px}
main{max-width:1180px;margin:0 auto;padding:24px 28px 60px;background:#fff}
h1{font-size:26px;margin:0 0 6px}
h2{font-size:21px;border-bottom:2px solid #1f4e79;padding-bottom:4px;margin-top:36px;
 color:#1f4e79}
h3{font-size:17px;margin:26px 0 8px}
.meta{color:#444;font-size:14px}
.meta td{padding:1px 14px 1px 0}
table.t{border-collapse:collapse;margin:8px 0 14px;font-size:13.5px;width:auto}
table.t th,table.t td{border:1px solid #c8ccd2;padding:4px 8px;text-align:right;
 vertical-align:top}
table.t th{background:#e8edf3;text-align:center}
table.t td.l,table.t th.l{text-align:left}
table.t td:first-child{white-space:nowrap}
table.t tr:nth-child(even) td{background:#fafbfc}
.badge{display:inline-block;padding:1px 8px;border-radius:9px;font-weight:bold;font-size:12px;
 color:#fff}
.pass{background:#2e7d32}.fail{background:#c62828}.na{background:#8a8f96}
.ref{background:#5c6bc0}
.failed{border-left:5px solid #c62828;background:#fdecea;padding:8px 12px;margin:8px 0}
.missing{border:1px dashed #aab;background:#f7f7fa;color:#555;padding:10px 12px;margin:10px 0;
 font-size:14px}
figure{margin:14px 0 22px;page-break-inside:avoid;break-inside:avoid}
figure img{max-width:100%;height:auto;display:block;border:1px solid #e2e4e8}
figcaption{font-size:13px;color:#333;margin-top:4px}
nav ul{columns:2;font-size:14px}
.note{font-size:13px;color:#555}
.bar{display:inline-block;height:10px;background:#1f4e79;vertical-align:middle}
code{font-size:13px}
section.scan{page-break-before:auto}
@media print{body{background:#fff;font-size:11pt}main{max-width:none;padding:0}
 h2{page-break-after:avoid}nav{display:none}table.t{font-size:9pt}
 .badge{-webkit-print-color-adjust:exact;print-color-adjust:exact}
 section.scan{page-break-before:always}}
"""


class Ctx:
    def __init__(self, out_dir, report):
        self.out_dir = out_dir
        self.figures_dir = os.path.join(out_dir, "figures")
        self.report = report
        self.scans = [s for s in report.get("scans", []) if isinstance(s, dict)]
        inst = report.get("instruments")
        self.instruments = [i for i in inst if isinstance(i, dict)] if isinstance(inst, list) \
            else []
        tc = report.get("truth_comparison")
        ti = tc.get("instruments") if isinstance(tc, dict) else None
        if isinstance(tc, dict) and ti is None:
            ti = {k: v for k, v in tc.items() if isinstance(v, dict) and k != "scans"}
        if isinstance(ti, list):
            ti = {str(get(x, "name")): x for x in ti if isinstance(x, dict)}
        self.truth_instruments = ti if isinstance(ti, dict) else {}
        self.warnings = []
        self.n_figures = 0
        self.missing = []  # (scan id, figure kind, what, why, drawing failed) of absent figures
        self.precomputed = {}  # (scan id, kind) -> figure HTML drawn ahead by a worker
        self.no_figures = None  # why matplotlib cannot be used, when it cannot


def img_html(data, alt, cap, scan_id, kind):
    b64 = base64.b64encode(data).decode("ascii")
    return ('<figure><img src="data:image/png;base64,%s" alt="%s" data-scan="%s" '
            'data-figure="%s"><figcaption>%s</figcaption></figure>'
            % (b64, esc(alt), esc(scan_id), esc(kind), cap))


def missing_html(what, why, scan_id, kind):
    return ('<div class="missing" data-scan="%s" data-figure="%s"><b>%s</b>: not available '
            '(%s).</div>' % (esc(scan_id), esc(kind), esc(what), esc(why)))


def figure(ctx, fn, what, scan_id, kind, *args):
    """The figure's HTML: drawn ahead by a worker (ctx.precomputed), or drawn now. A figure that
    cannot be drawn becomes a note saying why, and is listed in ctx.missing (the page's summary
    of missing figures): Unavailable for an absent table or column, any other exception for a
    figure that failed (also a warning)."""
    key = (str(scan_id), kind)
    if key in ctx.precomputed:
        return ctx.precomputed.pop(key)
    if ctx.no_figures:
        ctx.missing.append((str(scan_id), kind, what, ctx.no_figures, True))
        return missing_html(what, ctx.no_figures, scan_id, kind)
    try:
        data, alt, cap = fn(ctx, *args)
        ctx.n_figures += 1
        return img_html(data, alt, cap, scan_id, kind)
    except Unavailable as ex:
        mpl().close("all")
        ctx.missing.append((str(scan_id), kind, what, str(ex), False))
        return missing_html(what, str(ex), scan_id, kind)
    except Exception as ex:  # a broken figure must not lose the report
        mpl().close("all")
        why = "could not be drawn: %s: %s" % (type(ex).__name__, ex)
        ctx.warnings.append("%s %s: %s: %s" % (scan_id, kind, type(ex).__name__, ex))
        ctx.missing.append((str(scan_id), kind, what, why, True))
        return missing_html(what, why, scan_id, kind)


def table(headers, rows, left=(0,)):
    h = "".join('<th class="l">%s</th>' % esc(x) if i in left else "<th>%s</th>" % esc(x)
                for i, x in enumerate(headers))
    body = []
    for r in rows:
        body.append("<tr>" + "".join(
            '<td class="l">%s</td>' % c if i in left else "<td>%s</td>" % c
            for i, c in enumerate(r)) + "</tr>")
    return '<table class="t"><thead><tr>%s</tr></thead><tbody>%s</tbody></table>' % (
        h, "".join(body))


def status_cell(s):
    st = s.get("status")
    if st == "ok":
        return '<span class="badge pass">ok</span>'
    return '<span class="badge fail">%s</span>' % esc(st if st else "unknown")


def scan_id_cell(s):
    sid = str(s.get("id", "?"))
    return '<a href="#scan-%s">%s</a>' % (esc(safe_name(sid)), esc(sid))


def duration(s):
    a, b = num(s.get("t_start_tdb_s")), num(s.get("t_end_tdb_s"))
    return fmt(b - a, 1) if a is not None and b is not None else DASH


def section_overview(ctx):
    rows = []
    for s in ctx.scans:
        rts = s.get("range_to_surface_m")
        rows.append([scan_id_cell(s), esc(s.get("instrument")), esc(s.get("kind")),
                     status_cell(s), esc(s.get("utc_start") or DASH), duration(s),
                     fmt_int(s.get("n_shots")), fmt_int(s.get("n_used")),
                     DASH if num(get(rts, "min")) is None and num(get(rts, "max")) is None
                     else "%s \u2013 %s" % (fmt(get(rts, "min"), 1), fmt(get(rts, "max"), 1))])
    out = ["<h2 id='overview'>Scans</h2>",
           table(["scan", "instrument", "kind", "status", "start (UTC)", "duration (s)",
                  "shots read", "shots used", "range to surface (m)"], rows, left=(0, 1, 2, 4))]
    failed = [s for s in ctx.scans if s.get("status") != "ok"]
    for s in failed:
        out.append('<div class="failed"><b>%s</b> (%s): %s: %s</div>' % (
            esc(s.get("id")), esc(s.get("instrument")), esc(s.get("status") or "unknown status"),
            esc(s.get("reason") or "no reason given")))
    return "\n".join(out)


def section_requirement(ctx):
    rows = []
    for s in ctx.scans:
        req = s.get("requirement") if isinstance(s.get("requirement"), dict) else {}
        sg = num(get(s, "precision", "sg_sd_m"))
        ref = is_reference_scan(ctx, s)
        # A scan that was not calibrated has no verdict, whatever flags it carries.
        evaluated = s.get("status") == "ok" and num(req.get("limit_3sigma_m")) is not None
        c = s.get("calibration")
        if ref:
            bias_txt = fmt(get(c, "range_bias_m"), None, "m", signed=True) + " (a priori)"
            mean_verdict = REFERENCE_BADGE
        else:
            bias_txt = fmt_pm(get(c, "range_bias_m"), get(c, "range_bias_sigma_m"), None, "m")
            mean_verdict = badge(req.get("mean_error_ok") if evaluated else None)
        rows.append([scan_id_cell(s), esc(s.get("instrument")),
                     fmt(req.get("limit_3sigma_m"), None, "m"), bias_txt, mean_verdict,
                     fmt(3 * sg if sg is not None else None, None, "m"),
                     badge(req.get("variation_ok") if evaluated else None)])
    return ("<h2 id='requirement'>Requirement check</h2>"
            "<p class='note'>Limit (3\u03c3) = fixed + fraction \u00d7 mean range to the "
            "surface. Mean error: |range bias| against the limit; variation: 3 \u00d7 "
            "SG-detrended SD against the limit; n/a: the scan was not calibrated. The reference "
            "instrument (OLA) is not calibrated here: its range bias is the a-priori value, so it "
            "has no mean-error verdict; its variation is measured.</p>" +
            table(["scan", "instrument", "limit 3\u03c3", "range bias \u00b1 1\u03c3",
                   "mean error", "3 \u00d7 sg_sd", "variation"], rows, left=(0, 1)))


def section_calibration(ctx):
    rows = []
    for s in ctx.scans:
        c = s.get("calibration")
        bo, bos = vec(get(c, "boresight_mdeg"), 2), vec(get(c, "boresight_sigma_mdeg"), 2)
        tc = get(c, "trajectory_correction_m")
        tcs = get(c, "trajectory_correction_sigma_m")
        of, om = num(get(c, "outlier_fraction")), num(get(c, "outlier_mean_m"))
        if is_reference_scan(ctx, s):
            cells = [REFERENCE_BADGE + " " + fmt(get(c, "range_bias_m"), None, "m", signed=True),
                     "a priori " + fmt(bo[0], None, "mdeg", signed=True),
                     "a priori " + fmt(bo[1], None, "mdeg", signed=True)]
        else:
            cells = [fmt_pm(get(c, "range_bias_m"), get(c, "range_bias_sigma_m"), None, "m"),
                     fmt_pm(bo[0], bos[0], None, "mdeg"), fmt_pm(bo[1], bos[1], None, "mdeg")]
        rows.append([scan_id_cell(s), esc(s.get("instrument"))] + cells +
                    [fmt_vec(tc, 3, "m", tcs if isinstance(tcs, list) else None)
                     if isinstance(tc, list) else DASH,
                     "%s at %s" % (fmt_pct(of), fmt(om, 2, "m"))
                     if of is not None and om is not None else DASH])
    out = ["<h2 id='calibration'>Range bias and boresight</h2>",
           "<h3>Per scan</h3>",
           "<p class='note'>Totals to apply to the nominal mounting (a-priori included), "
           "\u00b1 1\u03c3. OLA is the reference: its bias and boresight are the a-priori "
           "values, not measurements (shown as \u201creference (a priori)\u201d); what OLA's "
           "scans measure is the trajectory correction (\u00b1 1\u03c3 per component). "
           "Near-side outliers: the fraction of the fitted pixels and the mean displacement "
           "toward the spacecraft of the outlier component the flash fit models (after the "
           "outlier filter).</p>",
           table(["scan", "instrument", "range bias \u00b1 1\u03c3",
                  "boresight dx \u00b1 1\u03c3", "boresight dy \u00b1 1\u03c3",
                  "trajectory correction (x, y, z) \u00b1 1\u03c3", "near-side outliers"],
                 rows, left=(0, 1))]
    out.append(calibration_icp_table(ctx))
    out.append("<h3 id='trajectory'>Trajectory correction over the campaign</h3>")
    out.append(figure(ctx, fig_trajectory, "Trajectory correction over the campaign",
                      "campaign", "trajectory"))
    rows = []
    for i in ctx.instruments:
        bo, bos = vec(i.get("boresight_mdeg"), 2), vec(i.get("boresight_sigma_mdeg"), 2)
        n_scans = num(i.get("n_scans"))
        if n_scans is None:
            n_scans = sum(1 for s in ctx.scans if s.get("instrument") == i.get("name"))
        n_ok = num(i.get("n_scans_ok"))
        if n_ok is None:
            n_ok = sum(1 for s in ctx.scans if s.get("instrument") == i.get("name")
                       and s.get("status") == "ok")
        chi = i.get("chi2_per_dof")
        if is_reference_instrument(ctx, i.get("name")):
            est = [REFERENCE_BADGE + " " + fmt(i.get("range_bias_m"), None, "m", signed=True),
                   "a priori " + fmt(bo[0], None, "mdeg", signed=True),
                   "a priori " + fmt(bo[1], None, "mdeg", signed=True)]
        else:
            est = [fmt_pm(i.get("range_bias_m"), i.get("range_bias_sigma_m"), None, "m"),
                   fmt_pm(bo[0], bos[0], None, "mdeg"), fmt_pm(bo[1], bos[1], None, "mdeg")]
        jsize = get(i, "range_jumps", "size_m")
        rows.append([esc(i.get("name")), "%d / %d" % (n_ok, n_scans),
                     ", ".join(fmt(v, 2) for v in vec(chi, 3)) if isinstance(chi, list) else DASH]
                    + est +
                    [fmt(i.get("sg_sd_m_max"), None, "m"), fmt_int(get(i, "range_jumps", "count")),
                     fmt_pm(jsize, get(i, "range_jumps", "size_sigma_m"), None, "m")
                     if num(get(i, "range_jumps", "size_sigma_m")) is not None
                     else fmt(jsize, None, "m", signed=True)])
    out.append("<h3 id='comparison'>GNC-1 vs GNC-2 vs OLA</h3>")
    out.append(figure(ctx, lambda c: fig_comparison(c), "Instrument comparison figure",
                      "campaign", "comparison"))
    out.append(table(["instrument", "scans ok / total", "\u03c7\u00b2/dof (bias, dx, dy)",
                      "range bias \u00b1 1\u03c3",
                      "boresight dx \u00b1 1\u03c3", "boresight dy \u00b1 1\u03c3",
                      "max sg_sd", "range jumps", "jump size"], rows, left=(0,)))
    return "\n".join(out)


def calibration_icp_table(ctx):
    """The calibration ICP's bias and boresight beside the GLS's, per flash scan, with their
    difference in combined sigmas (report.json registration.calibration_icp / agreement)."""
    rows = []
    for s in ctx.scans:
        if s.get("kind") != "flash":
            continue
        c = s.get("calibration")
        icp = get(s, "registration", "calibration_icp")
        ag = get(s, "registration", "agreement")
        if not isinstance(icp, dict):
            rows.append([scan_id_cell(s)] + [DASH] * 8)
            continue
        gb, gbs = vec(get(c, "boresight_mdeg"), 2), vec(get(c, "boresight_sigma_mdeg"), 2)
        ib, ibs = vec(icp.get("boresight_mdeg"), 2), vec(icp.get("boresight_sigma_mdeg"), 2)
        ds = vec(get(ag, "boresight_sigmas"), 2)
        sig = lambda v: fmt(v, 1, "σ", signed=True)
        agrees = get(ag, "agrees")
        rows.append([scan_id_cell(s),
                     fmt_pm(get(c, "range_bias_m"), get(c, "range_bias_sigma_m"), None, "m"),
                     fmt_pm(icp.get("range_bias_m"), icp.get("range_bias_sigma_m"), None, "m"),
                     fmt_pm(gb[0], gbs[0], None, "mdeg") + " / " +
                     fmt_pm(gb[1], gbs[1], None, "mdeg"),
                     fmt_pm(ib[0], ibs[0], None, "mdeg") + " / " +
                     fmt_pm(ib[1], ibs[1], None, "mdeg"),
                     "%s, %s / %s" % (sig(get(ag, "range_bias_sigmas")), sig(ds[0]), sig(ds[1])),
                     "%s (%s)" % (esc(icp.get("status") or DASH), fmt_int(icp.get("iterations"))),
                     fmt_int(icp.get("num_correspondences")),
                     badge(agrees).replace("PASS", "yes").replace("FAIL", "no")
                     if isinstance(agrees, bool) else DASH])
    if not rows:
        return ""
    return ("<h3 id='calibration-icp'>Calibration ICP beside the GLS (flash scans)</h3>"
            "<p class='note'>A second estimate of each flash scan's bias and boresight: the "
            "robust L1 point-to-plane ICP whose unknowns are the instrument's (every pixel "
            "re-projected at its parameters against the voxelised DTM and the OLA clouds; "
            "docs/registration.md). GLS sigmas are the totals of the table above; ICP sigmas "
            "are cluster-robust over frames. The difference is in combined sigmas, "
            "√(σ_ICP² + σ_GLS,stat²) (the trajectory and attitude "
            "terms are shared by both); beyond 3 it is a warning.</p>" +
            table(["scan", "GLS bias ± 1σ", "ICP bias ± 1σ",
                   "GLS boresight dx / dy", "ICP boresight dx / dy",
                   "ICP − GLS (bias, dx / dy)", "ICP status (iterations)", "pairs",
                   "agree"], rows, left=(0,)))


def section_registration(ctx):
    rows = []
    for s in ctx.scans:
        r = s.get("registration")
        wd = get(r, "weak_directions")
        wd_txt = DASH
        if isinstance(wd, list) and wd:
            wd_txt = "; ".join("(" + ", ".join(fmt(v, 2) for v in vec(w, len(w))) + ")"
                               for w in wd if isinstance(w, list))
        elif isinstance(wd, list):
            wd_txt = "none"
        conv = get(r, "converged")
        # Despite its name, the vector is in IcpResult::covariance's order (registration/icp.hpp):
        # translation (m) first, then rotation (rad).
        sig = vec(get(r, "sigma_rotation_rad_translation_m"), 6)
        rot_sig = [None if v is None else math.degrees(v) * 1e3 for v in sig[3:]]
        tr = get(r, "translation_m")
        rot = get(r, "rotation_mdeg")
        tr_mm = [None if v is None else 1e3 * v for v in vec(tr, 3)]
        tr_sig_mm = [None if v is None else 1e3 * v for v in sig[:3]]
        rows.append([scan_id_cell(s),
                     fmt_vec(tr_mm, 1, "mm", tr_sig_mm) if isinstance(tr, list) else DASH,
                     fmt_vec(vec(rot, 3), 2, "mdeg", rot_sig) if isinstance(rot, list) else DASH,
                     fmt_int(get(r, "iterations")),
                     badge(conv).replace("PASS", "yes").replace("FAIL", "no"),
                     fmt(get(r, "median_abs_point_to_plane_m"), None, "m"), esc(wd_txt)])
    return ("<h2 id='registration'>Registration to the DTM</h2>"
            "<p class='note'>Rigid ICP of each scan's cloud to the DTM (reported, not used for "
            "the estimate; flash scans with a prior of 1 m and 10 mdeg: the directions a strip "
            "cannot see are held at the prior and listed as weak): translation and rotation "
            "\u00b1 1\u03c3 (from "
            "sigma_rotation_rad_translation_m, which holds the translation (m) first, then the "
            "rotation (rad), the order of registration/icp.hpp); weak directions are unit "
            "6-vectors in the same order.</p>" +
            table(["scan", "translation (x, y, z) \u00b1 1\u03c3",
                   "rotation (x, y, z) \u00b1 1\u03c3", "iterations", "converged",
                   "median |point-to-plane|", "weak directions"], rows, left=(0, 6)))


def section_precision(ctx):
    rows = []
    for s in ctx.scans:
        pr = s.get("precision")
        n = get(pr, "n")
        if num(n) is None:
            n = get(s, "prefit", "n") if s.get("kind") == "flash" else s.get("n_used")
        rows.append([scan_id_cell(s), esc(s.get("instrument")),
                     fmt(get(s, "prefit", "mean_m"), None, "m", signed=True),
                     fmt(get(s, "prefit", "sd_m"), None, "m"),
                     fmt(get(pr, "sg_sd_m"), None, "m"), fmt_int(get(pr, "sg_window")),
                     fmt_int(get(pr, "sg_order")), fmt_int(n)])
    return ("<h2 id='precision'>Precision (Table 3)</h2>"
            "<p class='note'>sg_sd: SD of the pre-fit residuals after removing their "
            "Savitzky-Golay smoothing, detected jump frames left out; n: frames (flash) or shots "
            "(scanning) used.</p>" +
            table(["scan", "instrument", "pre-fit mean", "pre-fit SD", "sg_sd",
                   "SG window", "SG order", "n"], rows, left=(0, 1)))


def section_jumps(ctx):
    rows = []
    for s in ctx.scans:
        j = s.get("range_jumps")
        fr = j.get("frames") if isinstance(j, dict) else None
        frac = num(get(j, "fraction"))
        rows.append([scan_id_cell(s), esc(s.get("instrument")), fmt_int(get(j, "count")),
                     fmt_pct(frac),
                     fmt_pm(get(j, "size_m"), get(j, "size_sigma_m"), None, "m"),
                     esc(abbreviate_frames(fr) if isinstance(fr, list) else DASH)])
    return ("<h2 id='jumps'>Range jumps</h2>" +
            table(["scan", "instrument", "count", "fraction of frames", "size \u00b1 1\u03c3",
                   "frames (0-based)"], rows, left=(0, 1, 5)))


def section_rejected(ctx):
    reasons = []
    for s in ctx.scans:
        r = s.get("rejected")
        if isinstance(r, dict):
            for k in r:
                if k not in reasons:
                    reasons.append(k)
    rows = []
    for s in ctx.scans:
        r = s.get("rejected") if isinstance(s.get("rejected"), dict) else {}
        vals = [num(r.get(k)) for k in reasons]
        tot = sum(v for v in vals if v is not None)
        n_shots, n_used = num(s.get("n_shots")), num(s.get("n_used"))
        if n_shots is None or n_used is None:
            acc = DASH
        elif abs(n_used + tot - n_shots) < 0.5:
            acc = "yes"
        else:
            acc = "no (%+d)" % int(round(n_used + tot - n_shots))
        rows.append([scan_id_cell(s), fmt_int(n_shots), fmt_int(n_used)] +
                    [fmt_int(v) for v in vals] + [fmt_int(tot), acc])
    return ("<h2 id='rejected'>Rejected shots</h2>"
            "<p class='note'>Flash scans count pixel samples (frames \u00d7 window pixels). "
            "Last column: whether used + rejected = read.</p>" +
            table(["scan", "read", "used"] + [r.replace("_", " ") for r in reasons] +
                  ["rejected", "accounted"], rows, left=(0,)))


def section_truth(ctx):
    """truth_comparison: {"instruments": {name: {quantity: {estimate, truth, error}}},
    "scans": {id: {"noise_sd_m": truth, "sg_sd_m": estimate} or {quantity: {...}}}}."""
    tc = ctx.report.get("truth_comparison")
    if tc is None:
        return ""
    out = ["<h2 id='truth'>Estimate against the simulator's truth</h2>"]
    rows = []
    inst_rows = {str(get(i, "name")): i for i in ctx.instruments}

    def unit_of(q):
        return "mdeg" if "mdeg" in q else ("m" if q.endswith("_m") else "")

    def sigmas_of(name, q):
        i = inst_rows.get(name)
        if q == "range_bias_m":
            return [num(get(i, "range_bias_sigma_m"))]
        if q == "boresight_mdeg":
            return vec(get(i, "boresight_sigma_mdeg"), 2)
        return []

    def as_list(v):
        return v if isinstance(v, list) else [v]

    def add(group, entries):
        for name, qs in entries.items():
            if not isinstance(qs, dict):
                continue
            if "noise_sd_m" in qs and "sg_sd_m" in qs and not isinstance(qs.get("sg_sd_m"), dict):
                est, tru = num(qs.get("sg_sd_m")), num(qs.get("noise_sd_m"))
                ratio = fmt(est / tru, 3) if est is not None and tru else DASH
                rows.append([esc(group), esc(name), "precision: sg_sd vs noise SD",
                             fmt(est, None, "m"), fmt(tru, None, "m"),
                             fmt(est - tru, None, "m", signed=True)
                             if est is not None and tru is not None else DASH,
                             "ratio %s (white noise: 0.978)" % ratio])
                continue
            ref = group == "instrument" and is_reference_instrument(ctx, name)
            for q, v in qs.items():
                if q == "name":
                    continue
                u = unit_of(q)
                label = q[:-len(u) - 1] if u and q.endswith("_" + u) else q
                if not (isinstance(v, dict) and any(k in v for k in ("estimate", "truth",
                                                                     "error"))):
                    rows.append([esc(group), esc(name), esc(label), esc(str(v)), DASH, DASH,
                                 DASH])
                    continue
                sig = sigmas_of(name, q) if group == "instrument" else []
                est, tru, err = as_list(v.get("estimate")), as_list(v.get("truth")), \
                    as_list(v.get("error"))
                n = max(len(est), len(tru), len(err))
                comp = ["dx", "dy", "dz"] if n > 1 else [""]
                for k in range(n):
                    e_k = num(est[k]) if k < len(est) else None
                    t_k = num(tru[k]) if k < len(tru) else None
                    r_k = num(err[k]) if k < len(err) else None
                    if r_k is None and e_k is not None and t_k is not None:
                        r_k = e_k - t_k
                    s_k = sig[k] if k < len(sig) else None
                    qname = label + (" " + comp[k] if n > 1 and k < len(comp) else "")
                    if ref:
                        est_txt = fmt(e_k, None, u, signed=True) + " (a priori)"
                        in_sig = REFERENCE_BADGE + " not estimated"
                    else:
                        est_txt = fmt_pm(e_k, s_k, None, u)
                        in_sig = (fmt(r_k / s_k, 1, signed=True) + " \u03c3"
                                  if r_k is not None and s_k else DASH)
                    rows.append([esc(group), esc(name), esc(qname), est_txt,
                                 fmt(t_k, None, u, signed=True),
                                 fmt(r_k, None, u, signed=True), in_sig])

    if ctx.truth_instruments:
        add("instrument", ctx.truth_instruments)
    sc = tc.get("scans") if isinstance(tc, dict) else None
    if isinstance(sc, list):
        sc = {str(get(x, "id")): x for x in sc if isinstance(x, dict)}
    if isinstance(sc, dict):
        add("scan", sc)
    if not rows:
        out.append("<p class='note'>truth_comparison is present but holds no entries in the "
                   "expected form.</p>")
    else:
        out.append("<p class='note'>The run was given the simulated campaign's truth "
                   "(<code>--truth</code>). error = estimate \u2212 truth; error / \u03c3 "
                   "divides it by the instrument's combined 1\u03c3 (|error / \u03c3| below 2 "
                   "for about 95 % of honest estimates). For precision, Savitzky-Golay "
                   "detrending (cubic, 51 points) of white noise gives about 0.978 of its "
                   "SD.</p>")
        out.append(table(["", "name", "quantity", "estimate \u00b1 1\u03c3", "truth", "error",
                          "error / \u03c3"], rows, left=(0, 1, 2)))
    return "\n".join(out)


def section_stages(ctx):
    st = ctx.report.get("stages_s")
    if not isinstance(st, dict) or not st:
        return ("<h2 id='stages'>Stage timings</h2><p class='note'>No stage timings in "
                "report.json.</p>")
    vals = [(k, num(v)) for k, v in st.items() if not str(k).startswith("total")]
    totals = [(k, num(v)) for k, v in st.items() if str(k).startswith("total")]
    tot = sum(v for _, v in vals if v is not None)
    rows = []
    for k, v in vals:
        share = 100 * v / tot if v is not None and tot > 0 else None
        bar = '<span class="bar" style="width:%dpx"></span>' % int(round(2 * share)) \
            if share is not None else ""
        rows.append([esc(k), fmt(v, 1), fmt(share, 1), bar])
    rows.append(["<b>sum of the stages</b>", "<b>%s</b>" % fmt(tot, 1), "100.0", ""])
    for k, v in totals:
        rows.append([esc(k), fmt(v, 1), "", ""])
    return ("<h2 id='stages'>Stage timings</h2>"
            "<p class='note'>Seconds per stage summed over the scans; scans of a pass run "
            "concurrently, so the sum can exceed the wall time (total_before_report).</p>" +
            table(["stage", "seconds", "share (%)", ""], rows, left=(0, 3)))


def section_scan(ctx, s):
    sid = str(s.get("id", "?"))
    out = ["<section class='scan'><h3 id='scan-%s'>%s: %s (%s) %s</h3>" % (
        esc(safe_name(sid)), esc(sid), esc(s.get("instrument")), esc(s.get("kind")),
        status_cell(s))]
    if s.get("status") != "ok":
        out.append('<div class="failed"><b>Calibration %s</b>: %s</div>' % (
            esc(s.get("status") or "status unknown"), esc(s.get("reason") or "no reason given")))
    c = s.get("calibration")
    bo, bos = vec(get(c, "boresight_mdeg"), 2), vec(get(c, "boresight_sigma_mdeg"), 2)
    if is_reference_scan(ctx, s):
        cal = ("<td>bias %s (a priori)</td><td>boresight %s / %s (a priori)</td>" % (
            fmt(get(c, "range_bias_m"), None, "m", signed=True),
            fmt(bo[0], None, "mdeg", signed=True), fmt(bo[1], None, "mdeg", signed=True)))
    else:
        cal = "<td>bias %s</td><td>boresight %s / %s</td>" % (
            fmt_pm(get(c, "range_bias_m"), get(c, "range_bias_sigma_m"), None, "m"),
            fmt_pm(bo[0], bos[0], None, "mdeg"), fmt_pm(bo[1], bos[1], None, "mdeg"))
    out.append("<table class='meta'><tr><td>start %s UTC</td><td>duration %s s</td>"
               "<td>shots used %s of %s</td><td>pre-fit %s (mean) / %s (SD)</td></tr>"
               "<tr><td>sg_sd %s</td>%s<td>jumps %s</td></tr></table>" % (
                   esc(s.get("utc_start") or DASH), duration(s), fmt_int(s.get("n_used")),
                   fmt_int(s.get("n_shots")),
                   fmt(get(s, "prefit", "mean_m"), None, "m", signed=True),
                   fmt(get(s, "prefit", "sd_m"), None, "m"),
                   fmt(get(s, "precision", "sg_sd_m"), None, "m"), cal,
                   fmt_int(get(s, "range_jumps", "count"))))
    notes = scan_notes(s)
    if notes:
        out.append("<ul class='notes'>" + "".join(
            "<li><b>%s</b>: %s</li>" % (esc(k), esc(human_text(v)))
                                                 for k, v in notes) + "</ul>")
    if s.get("activity") == "limb-crossing" and s.get("limb"):
        return section_limb(ctx, s, out)
    out.append(figure(ctx, fig_prefit, "Pre-fit residuals against time", sid, "prefit", s))
    out.append(figure(ctx, fig_cloud, "Registered cloud over the hillshade", sid, "cloud", s))
    samples = None
    why = None
    try:
        samples = residual_samples(ctx, s)
    except Unavailable as ex:
        why = str(ex)
    except Exception as ex:
        why = "could not be read: %s: %s" % (type(ex).__name__, ex)
        ctx.warnings.append("%s residual samples: %s" % (sid, why))
    for axis, what in (("intensity", "Residuals against intensity"),
                       ("range", "Residuals against range")):
        if samples is None:
            ctx.missing.append((sid, axis, what, why, False))
            out.append(missing_html(what, why, sid, axis))
        else:
            out.append(figure(ctx, fig_vs, what, sid, axis, s, samples, axis))
    if s.get("kind") == "flash":
        out.append(figure(ctx, fig_sg, "SG-detrended residual series", sid, "sg", s))
        out.append(figure(ctx, fig_hist, "Residual histograms with the fitted noise", sid,
                          "hist", s, samples))
    out.append("</section>")
    ctx.contribution = None
    try:
        ctx.contribution = campaign_samples(s, samples)
    except Exception as ex:
        ctx.warnings.append("%s campaign samples: %s: %s" % (sid, type(ex).__name__, ex))
    _CSV_CACHE.clear()  # the next scan reads other tables; keep the memory flat
    return "\n".join(out)


def limb_frames_table(ctx, scan):
    p = table_path(ctx.out_dir, scan, "limb_frames", "limb_frames.csv")
    if not p:
        raise Unavailable("limb_frames.csv was not written for this scan")
    t = read_csv(p, max_rows=None)
    need(t, "limb_frames.csv", "t_tdb_s", "gain", "n_valid", "n_predicted", "width")
    return t


def fig_limb_residuals(ctx, scan):
    """Residual against incidence and against range, samples and the scan's bins."""
    import numpy as np

    plt = mpl()
    p = table_path(ctx.out_dir, scan, "limb_pixels", "limb_pixels.csv")
    if not p:
        raise Unavailable("limb_pixels.csv was not written for this scan")
    t = read_csv(p)
    need(t, "limb_pixels.csv", "incidence_deg", "model_range_m", "residual_m")
    r = t["residual_m"]
    ok = np.isfinite(r)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4), sharey=True)
    fig.subplots_adjust(left=0.07, right=0.985, top=0.9, bottom=0.14, wspace=0.06)
    lim = robust_limits(r[ok]) if ok.any() else None
    for ax, col, key, lo_k, hi_k, label in (
            (axes[0], "incidence_deg", "incidence_bins", "incidence_deg_min",
             "incidence_deg_max", "incidence angle (deg)"),
            (axes[1], "model_range_m", "range_bins", "range_m_min", "range_m_max",
             "model range to the surface (m)")):
        x = t[col]
        idx = np.flatnonzero(ok)[decimate(int(ok.sum()), MAX_SCATTER_POINTS)]
        ax.plot(x[idx], r[idx], ".", ms=1.5, mew=0, color="#1f4e79", alpha=0.3, label="pixel")
        bins = [b for b in (scan.get(key) or []) if num(b.get("median_m")) is not None]
        if bins:
            xc = [0.5 * (num(b[lo_k]) + num(b[hi_k])) for b in bins]
            med = [num(b["median_m"]) for b in bins]
            sd = [num(b.get("robust_sd_m")) or 0.0 for b in bins]
            ax.errorbar(xc, med, yerr=sd, fmt="o", color="#c0392b", ms=5, capsize=3,
                        label="bin median \u00b1 robust SD")
        if key == "range_bins" and bins:
            lims = [num(b.get("limit_3sigma_m")) for b in bins]
            if all(v is not None for v in lims):
                ax.plot(xc, lims, "--", color="#555", lw=1, label="requirement (3\u03c3 limit)")
                ax.plot(xc, [-v for v in lims], "--", color="#555", lw=1)
        ax.set_xlabel(label)
        ax.legend(handles=legend_proxies(ax), loc="lower left", fontsize=9)
    if lim:
        axes[0].set_ylim(*lim)
    axes[0].set_ylabel("post-fit residual (m)")
    fig.suptitle("%s: range residual against incidence and range" % scan_label(scan),
                 fontweight="bold")
    data = finish(fig, ctx.figures_dir, "%s_limb_residuals.png" % safe_name(scan.get("id")))
    walk = scan.get("range_walk") or {}
    cap = ("Post-fit range residuals of %s (returns on the body, every k-th sample) against the "
           "incidence angle and the model range, with the medians and robust SDs of the "
           "report's bins and, against range, the requirement's 3-sigma limit. Range-walk law: "
           "residual = %s + %s \u00d7 range \u00d7 IFOV \u00d7 tan(incidence)." % (
               esc(scan_label(scan)), fmt_pm(walk.get("offset_m"), walk.get("offset_sigma_m"),
                                             3, "m"),
               fmt_pm(walk.get("coefficient"), walk.get("coefficient_sigma"), 3)))
    return data, "%s: residual against incidence and range" % scan_label(scan), cap


def fig_limb_crossings(ctx, scan):
    """Returns seen against the model's pixels on the body around each crossing."""
    import numpy as np

    plt = mpl()
    t = limb_frames_table(ctx, scan)
    crossings = get(scan, "limb", "crossings") or []
    if not crossings:
        raise Unavailable("the window centre never crosses the limb in the model")
    n = len(crossings)
    cols = min(4, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
    fig.subplots_adjust(left=0.06, right=0.99, top=0.9, bottom=0.08, hspace=0.55, wspace=0.3)
    npix = t["width"] ** 2
    for k, c in enumerate(crossings):
        ax = axes[k // cols][k % cols]
        tp = num(c.get("t_predicted_tdb_s"))
        to = num(c.get("t_observed_tdb_s"))
        if tp is None:
            continue
        # The frames the edge crosses (the model's fraction strictly between 0 and 1), padded.
        near = np.abs(t["t_tdb_s"] - tp) <= 20.0
        frac = t["n_predicted"] / npix
        moving = near & (frac > 0.0) & (frac < 1.0)
        half = 20.0
        if moving.any():
            half = min(20.0, float(np.max(np.abs(t["t_tdb_s"][moving] - tp))) + 1.5)
        sel = np.abs(t["t_tdb_s"] - tp) <= half
        x = t["t_tdb_s"][sel] - tp
        ax.plot(x, t["n_valid"][sel] / npix[sel], ".-", ms=3, lw=0.8, color="#1f4e79",
                label="returns")
        ax.plot(x, t["n_predicted"][sel] / npix[sel], "-", lw=1.2, color="#c0392b",
                label="model on body")
        ax.axvline(0.0, color="#c0392b", lw=1, ls="--")
        if to is not None:
            ax.axvline(to - tp, color="#1f4e79", lw=1)
        ax.set_title("%s %d: %s s" % (c.get("kind", "?"), k + 1,
                                      fmt(None if to is None else to - tp, 3, signed=True)),
                     fontsize=10)
        ax.set_ylim(-0.05, 1.05)
        ax.tick_params(labelsize=8)
        if k // cols == rows - 1:
            ax.set_xlabel("s from the predicted crossing", fontsize=9)
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].axis("off")
    axes[0][0].legend(fontsize=7, loc="center left")
    fig.suptitle("%s: returns across each limb crossing" % scan_label(scan), fontweight="bold")
    data = finish(fig, ctx.figures_dir, "%s_limb_crossings.png" % safe_name(scan.get("id")))
    cap = ("For each limb crossing of %s's window centre: the fraction of the window's pixels "
           "with a return (blue) and the fraction the model puts on the body (red), against time "
           "from the predicted crossing (red dashed); the observed crossing (blue line) is "
           "fitted to the counts, and its offset in seconds is in each title." % esc(
               scan_label(scan)))
    return data, "%s: returns across each limb" % scan_label(scan), cap


def fig_limb_gain(ctx, scan):
    """AGC gain and returns per frame against time."""
    import numpy as np

    plt = mpl()
    t = limb_frames_table(ctx, scan)
    tt, tlabel = time_axis(scan, t["t_tdb_s"])
    fig, ax = plt.subplots(figsize=(11, 4.0))
    fig.subplots_adjust(left=0.075, right=0.92, top=0.9, bottom=0.15)
    ax.step(tt, t["gain"], where="post", color="#c0392b", lw=1.2, label="gain")
    ax.set_ylabel("AGC gain", color="#c0392b")
    ax2 = ax.twinx()
    npix = t["width"] ** 2
    ax2.plot(tt, t["n_valid"] / npix, ".", ms=2, color="#1f4e79", label="returns / pixels")
    ax2.set_ylabel("fraction of the window with a return", color="#1f4e79")
    ax2.set_ylim(-0.02, 1.02)
    ax2.grid(False)
    ax.set_xlabel(tlabel)
    ax.set_title("%s: AGC gain and returns against time" % scan_label(scan))
    data = finish(fig, ctx.figures_dir, "%s_limb_gain.png" % safe_name(scan.get("id")))
    settle = scan.get("agc") or []
    cap = ("AGC gain setting (red, steps) and the fraction of the window's pixels with a return "
           "(blue) per frame of %s; %d run%s of gain changes (report.json agc)." % (
               esc(scan_label(scan)), len(settle), "" if len(settle) == 1 else "s"))
    return data, "%s: gain and returns against time" % scan_label(scan), cap


def fig_limb_track(ctx, scan):
    """The window centre's ground track over the global hillshade, coloured by incidence."""
    import numpy as np

    t = limb_frames_table(ctx, scan)
    if "centre_lon_deg" not in t:
        raise Unavailable("limb_frames.csv has no ground track (an older xcal wrote it)")
    lon, lat, inc = t["centre_lon_deg"], t["centre_lat_deg"], t["centre_incidence_deg"]
    on = np.isfinite(lon) & np.isfinite(lat) & np.isfinite(inc)
    if not on.any():
        raise Unavailable("the window centre never meets the body in the model")
    plt = mpl()
    fig, ax = plt.subplots(figsize=(10, 6.2))
    fig.subplots_adjust(left=0.08, right=0.95, top=0.9, bottom=0.1)
    _, note = hillshade_background(ax, ctx, scan, ("limb_hillshade", "limb_hillshade.png"),
                                   ("limb_map", "limb_map.json"),
                                   ("lon_min_deg", "lon_max_deg", "lat_min_deg", "lat_max_deg"),
                                   aspect="auto")
    sc = ax.scatter(lon[on], lat[on], c=inc[on], s=6, cmap="viridis", vmin=0, vmax=90,
                    zorder=2, edgecolors="none")
    fig.colorbar(sc, ax=ax, pad=0.01).set_label("incidence at the window centre (deg)")
    # The track and a margin of a fifth of its extent (at least 10 deg), within the globe.
    pad_lon, pad_lat = max(10.0, 0.2 * np.ptp(lon[on])), max(10.0, 0.2 * np.ptp(lat[on]))
    ax.set_xlim(max(-180, lon[on].min() - pad_lon), min(180, lon[on].max() + pad_lon))
    ax.set_ylim(max(-90, lat[on].min() - pad_lat), min(90, lat[on].max() + pad_lat))
    ax.set_xlabel("longitude (deg, body-fixed)")
    ax.set_ylabel("latitude (deg)")
    ax.set_title("%s: ground track of the window centre" % scan_label(scan))
    data = finish(fig, ctx.figures_dir, "%s_limb_track.png" % safe_name(scan.get("id")))
    cap = ("Where the window centre of %s meets the body in the model (%d of %d frames; the "
           "others look past the limb), over the DTM's hillshade, coloured by the incidence "
           "angle there.%s" % (esc(scan_label(scan)), int(on.sum()), len(lon), note))
    return data, "%s: ground track" % scan_label(scan), cap


def limb_tables_html(s):
    """The limb-crossing numbers of a scan: crossings, pointing, rates, gain states."""
    lm = s.get("limb") or {}
    out = []
    rows = []
    for k, c in enumerate(lm.get("crossings") or []):
        tp, to = num(c.get("t_predicted_tdb_s")), num(c.get("t_observed_tdb_s"))
        rows.append([str(k + 1), esc(c.get("kind")), fmt(tp, 3, "s"),
                     fmt_pm(None if to is None or tp is None else to - tp, c.get("sigma_s"), 3,
                            "s"),
                     fmt(c.get("pointing_offset_mdeg"), 2, "mdeg", signed=True),
                     fmt_int(c.get("frames_used")), esc(c.get("note") or "")])
    if rows:
        out.append(table(["#", "kind", "predicted (TDB)", "observed \u2212 predicted",
                          "pointing offset", "frames", "note"], rows, left=(0, 1, 6)))
    bo, bos = vec(lm.get("boresight_mdeg"), 2), vec(lm.get("boresight_sigma_mdeg"), 2)
    xc = lm.get("cross_calibration") or {}
    xb, xbs = vec(xc.get("boresight_mdeg"), 2), vec(xc.get("boresight_sigma_mdeg"), 2)
    ds = vec(xc.get("difference_sigmas"), 2)
    out.append(table(["quantity", "from the crossings", "cross-calibration", "difference"], [
        ["boresight dx", fmt_pm(bo[0], bos[0], 2, "mdeg"), fmt_pm(xb[0], xbs[0], 2, "mdeg"),
         "%s \u03c3" % fmt(ds[0], 1, signed=True)],
        ["boresight dy", fmt_pm(bo[1], bos[1], 2, "mdeg"), fmt_pm(xb[1], xbs[1], 2, "mdeg"),
         "%s \u03c3" % fmt(ds[1], 1, signed=True)],
        ["timing offset", fmt_pm(lm.get("timing_offset_s"), lm.get("timing_offset_sigma_s"), 4,
                                 "s"), DASH, DASH],
        ["apparent size offset", fmt_pm(lm.get("size_offset"), lm.get("size_offset_sigma"), 5),
         DASH, DASH],
        ["false-return rate", fmt_pct(lm.get("false_return_rate"), 3), DASH, DASH],
        ["missed-return rate (< 60\u00b0)", fmt_pct(lm.get("missed_return_rate"), 3), DASH,
         DASH]]))
    grows = [[fmt_int(g.get("gain")), fmt_int(g.get("n_frames")), fmt_int(g.get("n_residuals")),
              fmt(g.get("median_m"), 3, "m", signed=True), fmt(g.get("robust_sd_m"), 3, "m"),
              fmt(g.get("mean_intensity_dn"), 0, "DN"), fmt(g.get("mean_valid_pixels"), 1)]
             for g in (s.get("gain_states") or [])]
    if grows:
        out.append(table(["gain", "frames", "residuals", "median", "robust SD",
                          "mean intensity", "returns / frame"], grows))
    return "\n".join(out)


def section_limb(ctx, s, out):
    sid = str(s.get("id", "?"))
    out.append(limb_tables_html(s))
    out.append(figure(ctx, fig_limb_residuals, "Residual against incidence and range", sid,
                      "limb_residuals", s))
    out.append(figure(ctx, fig_limb_crossings, "Returns across each limb", sid, "limb_crossings",
                      s))
    out.append(figure(ctx, fig_limb_gain, "Gain and returns against time", sid, "limb_gain", s))
    out.append(figure(ctx, fig_limb_track, "Ground track over the hillshade", sid, "limb_track",
                      s))
    out.append("</section>")
    ctx.contribution = None
    _CSV_CACHE.clear()
    return "\n".join(out)


def scan_notes(s):
    """The pipeline's own words about a scan (messages, fit summaries), where it wrote them."""
    notes = []
    for label, path in (("pre-fit channel", ("prefit", "channel")),
                        ("registration", ("registration", "termination")),
                        ("registration message", ("registration", "message")),
                        ("calibration ICP", ("registration", "calibration_icp", "message")),
                        ("precision", ("precision", "message")),
                        ("range jumps", ("range_jumps", "message")),
                        ("calibration fit", ("calibration", "fit")),
                        ("trajectory from", ("calibration", "trajectory_from")),
                        ("trajectory fit", ("calibration", "trajectory_fit"))):
        v = get(s, *path)
        if isinstance(v, str) and v.strip():
            notes.append((label, v.strip()))
    fj = num(get(s, "calibration", "frame_jitter_sd_m"))
    if fj is not None:
        notes.append(("frame-common jitter SD", fmt(fj, 3, "m")))
    tc = get(s, "calibration", "trajectory_correction_m")
    tcs = get(s, "calibration", "trajectory_correction_sigma_m")
    frame = get(s, "calibration", "trajectory_correction_frame")
    if isinstance(tc, list):
        notes.append(("trajectory correction \u00b1 1\u03c3",
                      fmt_vec(vec(tc, 3), 3, "m", vec(tcs, 3) if isinstance(tcs, list) else None)
                      + (" (%s frame)" % frame if isinstance(frame, str) else "")))
    tcr = get(s, "calibration", "trajectory_correction_rate_m_s")
    if isinstance(tcr, list):
        # m/s rates of a few 1e-7 are unreadable as metres: micrometres per second.
        notes.append(("trajectory correction rate",
                      fmt_vec([None if v is None else v * 1e6 for v in vec(tcr, 3)], 2,
                              "\u00b5m/s")))
    return notes


def _scan_section_safe(ctx, s):
    try:
        return section_scan(ctx, s)
    except Exception as ex:
        ctx.warnings.append("scan %s: %s: %s" % (s.get("id"), type(ex).__name__, ex))
        return ('<div class="missing">Scan %s could not be written: %s</div>'
                % (esc(s.get("id")), esc(ex)))


_POOL_CTX = None
CAMPAIGN_FIGURES = (  # (kind, what, function) of the campaign figures that need only report.json
    ("comparison", "Instrument comparison figure", lambda c: fig_comparison(c)),
    ("trajectory", "Trajectory correction over the campaign", lambda c: fig_trajectory(c)),
)


def _task(task):
    """One unit of work, in a forked worker or in this process: ("scan", i) -> the scan's
    section; ("campaign", k) -> a campaign figure. Returns what it added to the context."""
    ctx = _POOL_CTX
    n0, w0, m0 = ctx.n_figures, len(ctx.warnings), len(ctx.missing)
    t0 = time.time()
    what, i = task
    contribution = None
    if what == "scan":
        html = _scan_section_safe(ctx, ctx.scans[i])
        contribution = getattr(ctx, "contribution", None)
    else:
        kind, title, fn = CAMPAIGN_FIGURES[i]
        html = figure(ctx, fn, title, "campaign", kind)
    out = (task, html, ctx.n_figures - n0, ctx.warnings[w0:], ctx.missing[m0:], contribution,
           time.time() - t0)
    # The caller adds these to the context: leave it as it was (in this process too).
    ctx.n_figures = n0
    del ctx.warnings[w0:]
    del ctx.missing[m0:]
    return out


def _task_cost(ctx, task):
    """Bytes of table the task reads (scans), to hand out the longest tasks first."""
    what, i = task
    if what != "scan":
        return 0
    s = ctx.scans[i]
    total = 0
    for key, name in (("prefit", "prefit.csv"), ("pixels", "pixels.csv"),
                      ("registered", "registered.csv")):
        p = table_path(ctx.out_dir, s, key, name)
        if p:
            total += os.path.getsize(p)
    return total


def report_jobs(n_tasks):
    """XCAL_REPORT_JOBS, default the CPUs this process may use (at most 8)."""
    jobs = int(os.environ.get("XCAL_REPORT_JOBS", "0") or 0)
    if jobs <= 0:
        jobs = min(8, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                   else (os.cpu_count() or 1))
    return max(1, min(jobs, n_tasks))


def render_figures(ctx):
    """Draws every figure of the report: the scans' sections and the campaign figures are
    independent tasks, handed out longest first to forked workers (Agg backend, matplotlib
    imported once before the fork) and collected in the campaign's order, so the document does
    not depend on the number of workers; then the campaign-wide residual-against-range figure
    from what each scan contributed. Returns the scans' section HTML."""
    global _POOL_CTX
    _POOL_CTX = ctx
    tasks = [("scan", i) for i in range(len(ctx.scans))] + \
        [("campaign", k) for k in range(len(CAMPAIGN_FIGURES))]
    tasks.sort(key=lambda t: -_task_cost(ctx, t))
    jobs = report_jobs(len(tasks))
    results = None
    if jobs > 1 and not ctx.no_figures:
        try:
            import multiprocessing

            with multiprocessing.get_context("fork").Pool(jobs) as pool:
                results = list(pool.imap_unordered(_task, tasks, chunksize=1))
        except (ImportError, OSError) as ex:
            ctx.warnings.append("figures drawn in one process: %s" % ex)
            results = None
    if results is None:
        results = [_task(t) for t in tasks]
    ctx.jobs = jobs if results is not None else 1
    sections = [None] * len(ctx.scans)
    contributions = [None] * len(ctx.scans)
    ctx.task_seconds = 0.0
    for task, part, nfig, warns, missing, contribution, secs in sorted(
            results, key=lambda r: (r[0][0] != "scan", r[0][1])):
        ctx.n_figures += nfig
        ctx.warnings.extend(warns)
        ctx.missing.extend(missing)
        ctx.task_seconds += secs
        if task[0] == "scan":
            sections[task[1]] = part
            contributions[task[1]] = contribution
        else:
            ctx.precomputed[("campaign", CAMPAIGN_FIGURES[task[1]][0])] = part
    ctx.precomputed[("campaign", "range")] = figure(
        ctx, fig_campaign_range, "Residual against range over the campaign", "campaign",
        "range", contributions)
    return sections


def section_campaign_range(ctx):
    return ("<h2 id='campaign-range'>Residual against range, campaign-wide</h2>" +
            figure(ctx, lambda c: fig_campaign_range(c, []),
                   "Residual against range over the campaign", "campaign", "range"))


def section_missing(ctx):
    """In words: which figures are missing and why (a failed drawing first)."""
    if not ctx.missing:
        return ""
    failed = [m for m in ctx.missing if m[4]]
    items = "".join("<li><b>%s</b> of %s: %s%s</li>" % (
        esc(what), esc(sid), esc(why), " (the figure failed)" if bad else "")
        for sid, kind, what, why, bad in sorted(ctx.missing, key=lambda m: not m[4]))
    return ("<div class='%s' id='missing-figures'><b>%d figure%s missing%s</b><ul>%s</ul></div>"
            % ("failed" if failed else "missing", len(ctx.missing),
               "" if len(ctx.missing) == 1 else "s",
               " (%d could not be drawn)" % len(failed) if failed else "", items))


def build_html(ctx):
    r = ctx.report
    scan_parts = render_figures(ctx)
    camp = r.get("campaign") if isinstance(r.get("campaign"), str) else "(unnamed campaign)"
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    meta = [("campaign", esc(camp)), ("report generated", now),
            ("xcal version", esc(r.get("xcal_version") or "unknown"))]
    if isinstance(r.get("generated_utc"), str):
        meta.append(("run finished", esc(r["generated_utc"])))
    if isinstance(r.get("body"), str):
        meta.append(("body", esc(r["body"])))
    if isinstance(r.get("campaign_path"), str):
        meta.append(("campaign file", "<code>%s</code>" % esc(r["campaign_path"])))
    if isinstance(get(r, "model", "aberration"), str):
        meta.append(("aberration model", esc(get(r, "model", "aberration"))))
    meta.append(("report.json", "format %s, version %s" % (esc(r.get("format")),
                                                           esc(r.get("version")))))
    n_ok = sum(1 for s in ctx.scans if s.get("status") == "ok")
    meta.append(("scans", "%d (%d ok, %d not ok)" % (len(ctx.scans), n_ok, len(ctx.scans) - n_ok)))
    for i in ctx.instruments:  # results at a glance
        name = i.get("name")
        bo, bos = vec(i.get("boresight_mdeg"), 2), vec(i.get("boresight_sigma_mdeg"), 2)
        mine = [s for s in ctx.scans if s.get("instrument") == name and s.get("status") == "ok"
                and s.get("activity") != "limb-crossing"]  # a limb scan does not calibrate
        verdicts = [get(s, "requirement", k) for s in mine for k in ("mean_error_ok",
                                                                     "variation_ok")]
        if mine and all(v is True for v in verdicts):
            verdict = badge(True) + " requirement met (%d calibrated scan%s)" % (
                len(mine), "" if len(mine) == 1 else "s")
        elif any(v is False for v in verdicts):
            verdict = badge(False) + " requirement not met by %d of %d calibrated scans" % (
                sum(1 for s in mine if False in (get(s, "requirement", "mean_error_ok"),
                                                 get(s, "requirement", "variation_ok"))),
                len(mine))
        else:
            verdict = badge(None)
        if is_reference_instrument(ctx, name):
            meta.append((esc(name), "%s bias %s, boresight %s / %s: the a-priori values of the "
                         "reference, not estimated here" % (
                             REFERENCE_BADGE, fmt(i.get("range_bias_m"), None, "m", signed=True),
                             fmt(bo[0], None, "mdeg", signed=True),
                             fmt(bo[1], None, "mdeg", signed=True))))
            continue
        meta.append((esc(name), "bias %s; boresight %s / %s; %s" % (
            fmt_pm(i.get("range_bias_m"), i.get("range_bias_sigma_m"), None, "m"),
            fmt_pm(bo[0], bos[0], None, "mdeg"), fmt_pm(bo[1], bos[1], None, "mdeg"), verdict)))
    meta_html = "<table class='meta'>" + "".join(
        "<tr><td><b>%s</b></td><td>%s</td></tr>" % (k, v) for k, v in meta) + "</table>"
    parts = []
    sections = [section_overview, section_requirement, section_truth, section_calibration,
                section_precision, section_campaign_range, section_jumps, section_rejected,
                section_registration]
    for fn in sections:
        try:
            parts.append(fn(ctx))
        except Exception as ex:  # one broken section must not lose the rest
            ctx.warnings.append("%s: %s: %s" % (fn.__name__, type(ex).__name__, ex))
            parts.append('<div class="missing">Section %s could not be written: %s</div>'
                         % (esc(fn.__name__), esc(ex)))
    parts.append("<h2 id='scans'>Per-scan figures</h2>")
    parts.extend(scan_parts)
    parts.append(section_stages(ctx))
    nav = ["<nav><ul>"]
    for anchor, title in (("overview", "Scans"), ("requirement", "Requirement check"),
                          ("truth", "Estimate against truth"),
                          ("calibration", "Range bias and boresight"),
                          ("trajectory", "Trajectory correction over the campaign"),
                          ("comparison", "GNC-1 vs GNC-2 vs OLA"),
                          ("precision", "Precision (Table 3)"),
                          ("campaign-range", "Residual against range, campaign-wide"),
                          ("jumps", "Range jumps"),
                          ("rejected", "Rejected shots"), ("registration", "Registration"),
                          ("scans", "Per-scan figures"),
                          ("stages", "Stage timings")):
        if anchor == "truth" and r.get("truth_comparison") is None:
            continue
        nav.append("<li><a href='#%s'>%s</a></li>" % (anchor, title))
    nav.append("<li>scans: " + ", ".join(scan_id_cell(s) for s in ctx.scans) + "</li></ul></nav>")
    run_msgs = ""
    for key, title, cls in (("errors", "Errors reported by xcal run", "failed"),
                            ("warnings", "Warnings reported by xcal run", "missing")):
        v = r.get(key)
        if isinstance(v, list) and v:
            items = v[:50]
            more = "<li>\u2026 and %d more (see report.json)</li>" % (len(v) - 50) \
                if len(v) > 50 else ""
            run_msgs += ("<div class='%s'><b>%s</b><ul>%s%s</ul></div>"
                         % (cls, title, "".join("<li>%s</li>" % esc(human_text(x))
                                                for x in items), more))
    warn = run_msgs + section_missing(ctx)
    if ctx.warnings:
        warn += ("<div class='missing'><b>Report warnings</b><ul>" +
                "".join("<li>%s</li>" % esc(human_text(w)) for w in ctx.warnings) + "</ul></div>")
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=device-width, initial-scale=1'>"
            "<title>xcal report: %s</title><style>%s</style></head><body><main>"
            "<h1>xcal calibration report: %s</h1>%s%s%s%s"
            "<p class='note'>Generated by scripts/report.py from report.json and the tables "
            "under scans/; the figures are also in figures/.</p></main></body></html>\n"
            % (esc(camp), CSS, esc(camp), meta_html, "".join(nav), warn, "\n".join(parts)))


def load_report(out_dir):
    path = os.path.join(out_dir, "report.json")
    if not os.path.isfile(path):
        raise ReportInputError("%s is missing" % path)
    try:
        with open(path, "r", encoding="utf-8") as f:
            rep = json.load(f)
    except (OSError, UnicodeDecodeError) as ex:
        raise ReportInputError("%s cannot be read: %s" % (path, ex))
    except json.JSONDecodeError as ex:
        raise ReportInputError("%s is not valid JSON: line %d column %d: %s"
                               % (path, ex.lineno, ex.colno, ex.msg))
    if not isinstance(rep, dict):
        raise ReportInputError("%s: top level is not a JSON object" % path)
    if rep.get("format") != "xcal-report":
        raise ReportInputError("%s: \"format\" is %s, expected \"xcal-report\""
                               % (path, json.dumps(rep.get("format"))))
    if not isinstance(rep.get("scans"), list):
        raise ReportInputError("%s: \"scans\" is missing or not a list" % path)
    return rep


def tune_malloc():
    """glibc malloc: no mmap for large blocks and no trimming, so that the tables' large
    temporary buffers reuse heap pages instead of faulting in fresh ones every time (reading 10
    orbital-b tables: 2.1 s of system time -> 0.8 s). Like xcal's own tuning
    (docs/pipeline.md, "Memory allocator"); XCAL_MALLOC_TUNED=0 leaves glibc's defaults."""
    if os.environ.get("XCAL_MALLOC_TUNED") == "0" or not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-4, 0)  # M_MMAP_MAX
        libc.mallopt(-1, 2 ** 31 - 1)  # M_TRIM_THRESHOLD
    except (OSError, AttributeError):
        pass


def self_test():
    """Checks against independent truths (closed forms, seeded simulation); exit 0 or 1 with
    one line per failed check. Run as `report.py --self-test` (no output folder needed)."""
    import numpy as np

    errors = []

    def check(ok, what):
        if not ok:
            errors.append(what)

    # Savitzky-Golay: a cubic is reproduced exactly (also across a jump-excluded sample and a
    # gap); on white noise the detrended SD is sqrt(1 - h0) = 0.978 of the noise SD (h0 the
    # central weight of the 51-point cubic, 0.0441).
    t = np.arange(4000) * 0.1
    t[2000:] += 5.0  # a gap: two segments
    cubic = 0.3 + 0.01 * t - 2e-4 * t ** 2 + 1e-6 * t ** 3
    excl = np.zeros(t.size, bool)
    excl[::37] = True
    base, counted = sg_baseline(t, cubic, excl)
    check(float(np.nanmax(np.abs(base - cubic))) < 1e-9, "SG does not reproduce a cubic")
    check(int(counted.sum()) == int((~excl).sum()), "SG counts the excluded samples")
    y = np.random.default_rng(7).normal(0.0, 1.0, 60000)  # SD estimate to +- 0.003
    tw = np.arange(y.size, dtype=float)
    b, c = sg_baseline(tw, y, np.zeros(y.size, bool))
    ratio = float(np.std((y - b)[c]))
    check(abs(ratio - 0.978) < 0.01, "SG white-noise SD ratio %.4f, expected 0.978" % ratio)
    # Formatting: fixed decimals, never an exponent or more than 6 significant digits, a sigma
    # never printed as zero.
    check(fmt(0.24160969354245015, None, "m") == "0.242 m", "fmt of a metre value")
    check(fmt(-5.08182e-07 * 1e6, 2, "\u00b5m/s") == "-0.51 \u00b5m/s", "fmt of a rate")
    check(fmt(-0.0000001, 3) == "0.000", "negative zero")
    check(fmt(123456.789, 3) == "123457", "6 significant digits")
    check(fmt_pm(0.412, 0.0004, None, "m") == "+0.4120 \u00b1 0.0004 m", "small sigma")
    check("fixed" in fmt_pm(0.0, 0.0, None, "m"), "zero sigma said in words")
    check(fmt_int(38912345) == "38.912 M", "counts in millions")
    check(human_text("step 1e-06 rad, bias 0.24160969354245015 m") ==
          "step 0.000001 rad, bias 0.24161 m", "numbers in the pipeline's words")
    # Tables: comments, empty fields, CR LF, a status column, every k-th row.
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "t.csv")
        with open(p, "wb") as f:
            f.write(b"# c\nx,y,status\n1,2,valid\n# mid\n\n3,,outlier_5m\r\n5,6,valid\n")
        tab = _read_csv(p, ("status",), None)
        check(tab["x"].tolist() == [1, 3, 5] and np.isnan(tab["y"][1]) and
              tab["status"].tolist() == ["valid", "outlier_5m", "valid"], "CSV reader")
        with open(p, "w") as f:
            f.write("a,b\n" + "".join("%d,%d\n" % (i, 2 * i) for i in range(1000)))
        tab = _read_csv(p, (), 300)
        check(tab["a"].tolist() == list(range(0, 1000, 4)) and tab["_step"] == 4 and
              tab["_rows_total"] == 1000, "every k-th row")
        # A table cut by `xcal run --tables summary` (every 4th of 1000 rows written): the same
        # rows, and the full table's size, as reading the whole table.
        with open(p, "w") as f:
            f.write("# --tables summary: every 4-th of 1000 rows\na,b\n" +
                    "".join("%d,%d\n" % (i, 2 * i) for i in range(0, 1000, 4)))
        cut = _read_csv(p, (), 300)
        check(cut["a"].tolist() == tab["a"].tolist() and cut["_step"] == 4 and
              cut["_rows_total"] == 1000, "a summary table reads as the full one")
    for e in errors:
        print("report.py --self-test: FAILED: %s" % e, file=sys.stderr)
    if not errors:
        print("report.py --self-test: ok")
    return 1 if errors else 0


def main(argv):
    if argv[1:] == ["--self-test"]:
        return self_test()
    args = [a for a in argv[1:] if a != "--strict"]
    strict = len(args) != len(argv) - 1 or os.environ.get("XCAL_REPORT_STRICT") == "1"
    if len(args) != 1 or args[0] in ("-h", "--help"):
        print("usage: report.py [--strict] OUT  (reads OUT/report.json, writes OUT/report.html "
              "and OUT/figures/)", file=sys.stderr)
        return 2
    out_dir = args[0]
    t0 = time.time()
    tune_malloc()
    try:
        report = load_report(out_dir)
    except ReportInputError as ex:
        print("report.py: %s" % ex, file=sys.stderr)
        return 2
    if not os.environ.get("MPLCONFIGDIR"):
        home = os.path.expanduser("~")
        if not os.access(home, os.W_OK):
            os.environ["MPLCONFIGDIR"] = tempfile.mkdtemp(prefix="xcal-mpl-")
    ctx = Ctx(out_dir, report)
    os.makedirs(ctx.figures_dir, exist_ok=True)
    try:
        mpl()  # imported once here, so that forked workers share it
    except Exception as ex:
        ctx.no_figures = "matplotlib cannot be used by %s: %s: %s" % (
            sys.executable, type(ex).__name__, ex)
        print("report.py: %s; report.html has tables only and says so" % ctx.no_figures,
              file=sys.stderr)
    doc = build_html(ctx)
    path = os.path.join(out_dir, "report.html")
    tmp = os.path.join(out_dir, ".report.html.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(doc)
    os.replace(tmp, path)
    for w in ctx.warnings:
        print("report.py: warning: %s" % w, file=sys.stderr)
    failed = [m for m in ctx.missing if m[4]]
    if ctx.no_figures:
        print("report.py: %d figures missing: %s" % (len(failed), ctx.no_figures),
              file=sys.stderr)
    else:
        for sid, kind, what, why, _ in failed:
            print("report.py: figure missing: %s %s: %s" % (sid, kind, why), file=sys.stderr)
    print("report.py: wrote %s (%d figures, %d not available, %d failed; %.1f s, %d jobs)"
          % (path, ctx.n_figures, len(ctx.missing) - len(failed), len(failed),
             time.time() - t0, getattr(ctx, "jobs", 1)))
    if failed and strict:
        return 1
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv))
    except KeyboardInterrupt:
        sys.exit(130)
    except Exception as ex:  # internal failure: one line, status 1
        print("report.py: internal error: %s: %s" % (type(ex).__name__, ex), file=sys.stderr)
        sys.exit(1)
