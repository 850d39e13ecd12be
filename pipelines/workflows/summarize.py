#!/usr/bin/python3
"""One table and one figure across many xcal runs (docs/workflows.md).

  summarize.py --csv OUT.csv --png OUT.png NAME=REPORT[:TRUTH] [NAME=REPORT[:TRUTH] ...]

REPORT is a run's report.json, TRUTH (optional) the simulated campaign's truth.json. The table
has one row per scan of every run: the scan's status, range bias, boresight and precision with
their sigmas, its jump count, and where a truth is given the true values and the errors in
sigmas. The figure shows, per flash LIDAR, range bias and both boresight angles per scan with
1-sigma bars (and the truth as a cross), run after run.
"""

import argparse
import csv
import json
import math
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLUMNS = [
    "campaign", "scan", "instrument", "kind", "status", "range_bias_m", "range_bias_sigma_m",
    "boresight_dx_mdeg", "boresight_dx_sigma_mdeg", "boresight_dy_mdeg",
    "boresight_dy_sigma_mdeg", "sg_sd_m", "jumps", "truth_range_bias_m", "truth_dx_mdeg",
    "truth_dy_mdeg", "bias_error_sigmas", "dx_error_sigmas", "dy_error_sigmas", "reason",
]


def number(v):
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def sigmas(estimate, truth, sigma):
    if estimate is None or truth is None or not sigma:
        return None
    return (estimate - truth) / sigma


def rows_of(name, report, truth):
    rows = []
    instruments = (truth or {}).get("instruments", {})
    for s in report.get("scans", []):
        cal = s.get("calibration") or {}
        b = cal.get("boresight_mdeg") or [None, None]
        bs = cal.get("boresight_sigma_mdeg") or [None, None]
        t = instruments.get(s.get("instrument"), {}) if s.get("kind") == "flash" else {}
        tb = t.get("boresight_mdeg") or [None, None]
        row = {
            "campaign": name, "scan": s.get("id"), "instrument": s.get("instrument"),
            "kind": s.get("kind"), "status": s.get("status"),
            "range_bias_m": number(cal.get("range_bias_m")),
            "range_bias_sigma_m": number(cal.get("range_bias_sigma_m")),
            "boresight_dx_mdeg": number(b[0]), "boresight_dx_sigma_mdeg": number(bs[0]),
            "boresight_dy_mdeg": number(b[1]), "boresight_dy_sigma_mdeg": number(bs[1]),
            "sg_sd_m": number((s.get("precision") or {}).get("sg_sd_m")),
            "jumps": number((s.get("range_jumps") or {}).get("count")),
            "truth_range_bias_m": number(t.get("range_bias_m")),
            "truth_dx_mdeg": number(tb[0]), "truth_dy_mdeg": number(tb[1]),
            "reason": s.get("reason") or "",
        }
        row["bias_error_sigmas"] = sigmas(row["range_bias_m"], row["truth_range_bias_m"],
                                          row["range_bias_sigma_m"])
        row["dx_error_sigmas"] = sigmas(row["boresight_dx_mdeg"], row["truth_dx_mdeg"],
                                        row["boresight_dx_sigma_mdeg"])
        row["dy_error_sigmas"] = sigmas(row["boresight_dy_mdeg"], row["truth_dy_mdeg"],
                                        row["boresight_dy_sigma_mdeg"])
        rows.append(row)
    return rows


def write_csv(path, rows):
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r[k] is None else
                            (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]))
                        for k in COLUMNS})
    os.replace(tmp, path)


def write_png(path, rows):
    flash = [r for r in rows if r["kind"] == "flash"]
    instruments = sorted({r["instrument"] for r in flash}) or ["(none)"]
    panels = [("range_bias_m", "range_bias_sigma_m", "truth_range_bias_m", "range bias (m)"),
              ("boresight_dx_mdeg", "boresight_dx_sigma_mdeg", "truth_dx_mdeg",
               "boresight dx (mdeg)"),
              ("boresight_dy_mdeg", "boresight_dy_sigma_mdeg", "truth_dy_mdeg",
               "boresight dy (mdeg)")]
    fig, axes = plt.subplots(len(panels), len(instruments), squeeze=False,
                             figsize=(4.5 * len(instruments), 8.5), sharex="col")
    for c, inst in enumerate(instruments):
        mine = [r for r in flash if r["instrument"] == inst]
        for p, (key, skey, tkey, label) in enumerate(panels):
            ax = axes[p][c]
            ok = [(i, r) for i, r in enumerate(mine) if r[key] is not None]
            if ok:
                ax.errorbar([i for i, _ in ok], [r[key] for _, r in ok],
                            yerr=[r[skey] or 0.0 for _, r in ok], fmt="o", ms=4, capsize=3,
                            label="estimate, 1 sigma")
                truths = [(i, r[tkey]) for i, r in ok if r[tkey] is not None]
                if truths:
                    ax.plot([i for i, _ in truths], [t for _, t in truths], "x", color="k",
                            label="truth")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if p == 0:
                ax.set_title(inst)
                if ok:
                    ax.legend(fontsize=8)
            if p == len(panels) - 1:
                ax.set_xticks(range(len(mine)))
                ax.set_xticklabels([f'{r["campaign"]}\n{r["scan"]}' for r in mine], rotation=60,
                                   fontsize=7, ha="right")
    fig.suptitle(f"{len({r['campaign'] for r in rows})} runs: flash LIDAR estimates per scan")
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--csv", required=True)
    ap.add_argument("--png", required=True)
    ap.add_argument("runs", nargs="+", help="NAME=REPORT[:TRUTH]")
    a = ap.parse_args()
    rows = []
    for item in a.runs:
        if "=" not in item:
            sys.exit(f"summarize: {item}: expected NAME=REPORT[:TRUTH]")
        name, rest = item.split("=", 1)
        report_path, _, truth_path = rest.partition(":")
        with open(report_path) as f:
            report = json.load(f)
        truth = None
        if truth_path:
            with open(truth_path) as f:
                truth = json.load(f)
        rows += rows_of(name, report, truth)
    write_csv(a.csv, rows)
    write_png(a.png, rows)
    z = [abs(r[k]) for r in rows for k in ("bias_error_sigmas", "dx_error_sigmas",
                                            "dy_error_sigmas") if r[k] is not None]
    print(f"summarize: {len(a.runs)} runs, {len(rows)} scans"
          + (f", max |error| {max(z):.2f} sigma" if z else ""))


if __name__ == "__main__":
    main()
