#!/usr/bin/python3
"""Monte Carlo accuracy of xcal's calibration against simulated truth (docs/statistics.md).

Two modes:

  accuracy.py evaluate CAMPAIGN RUN [CAMPAIGN RUN ...]
  accuracy.py evaluate --root DIR        (every DIR/*/ holding campaign/truth.json and
                                          run/report.json)
      compares each run's report.json with its campaign's truth.json.

  accuracy.py bench --xcal EXE [--preset hard] [--seeds 1-24] [--jobs 2] [--keep DIR]
      simulates and runs one campaign per seed (at most --jobs at once, in a temporary folder
      removed afterwards unless --keep), then evaluates them.

Both end with one line

  bench accuracy: campaigns=N bias_rms_z=... dx_rms_z=... dy_rms_z=... max_abs_z=...
  bias_max_err_m=... boresight_max_err_mdeg=... jump_f1_min=... false_jump_frac_max=...
  sg_ratio_min=... sg_ratio_max=... seconds=...

computed per GNC scan (each scan's calibration against its instrument's truth): z = (estimate -
truth) / reported sigma for the range bias and both boresight angles; jump F1 per scan with true
jumps (detected range_jumps.frames against truth jump_frames); the false-jump fraction (detected
frames / frames) on scans without true jumps; sg ratio = precision.sg_sd_m / truth noise_sd_m.
A scan that failed, or a sigma that is missing or zero, counts as z = inf.
"""

import argparse
import concurrent.futures
import glob
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np


def load_json(path):
    with open(path) as f:
        return json.load(f)


def z_score(error, sigma):
    if error is None:
        return math.inf
    if sigma is None or not sigma > 0.0:
        return math.inf if error != 0.0 else 0.0
    return error / sigma


def f1_score(detected, truth):
    detected, truth = set(detected), set(truth)
    if not truth:
        return None
    tp = len(detected & truth)
    if tp == 0:
        return 0.0
    precision, recall = tp / len(detected), tp / len(truth)
    return 2.0 * precision * recall / (precision + recall)


def scan_rows(campaign_dir, run_dir):
    """One row per GNC scan of a campaign: errors, z-scores, jump scores, sg ratio."""
    truth = load_json(os.path.join(campaign_dir, "truth.json"))
    report = load_json(os.path.join(run_dir, "report.json"))
    rows = []
    for scan in report["scans"]:
        if scan.get("kind") != "flash":
            continue
        sid, name = scan["id"], scan["instrument"]
        ti = truth["instruments"][name]
        ts = truth["scans"].get(sid, {})
        row = {"campaign": campaign_dir, "scan": sid, "instrument": name,
               "status": scan.get("status"), "frames": ts.get("frames")}
        cal = scan.get("calibration") or {}
        ok = scan.get("status") == "ok" and cal.get("range_bias_m") is not None
        bias = cal.get("range_bias_m") if ok else None
        bs = cal.get("boresight_mdeg") if ok else None
        bias_sigma = cal.get("range_bias_sigma_m")
        bs_sigma = cal.get("boresight_sigma_mdeg") or [None, None]
        row["bias_err_m"] = None if bias is None else bias - ti["range_bias_m"]
        row["bias_sigma_m"] = bias_sigma
        row["bias_z"] = z_score(row["bias_err_m"], bias_sigma)
        for axis, key in ((0, "dx"), (1, "dy")):
            err = None if bs is None or bs[axis] is None else bs[axis] - ti["boresight_mdeg"][axis]
            row[key + "_err_mdeg"] = err
            row[key + "_sigma_mdeg"] = bs_sigma[axis]
            row[key + "_z"] = z_score(err, bs_sigma[axis])
        detected = (scan.get("range_jumps") or {}).get("frames") or []
        true_jumps = ts.get("jump_frames") or []
        row["true_jumps"] = len(true_jumps)
        row["detected_jumps"] = len(detected)
        row["jump_f1"] = f1_score(detected, true_jumps)
        frames = ts.get("frames") or 0
        row["false_jump_frac"] = (len(detected) / frames if frames else math.inf) \
            if not true_jumps else None
        sg = (scan.get("precision") or {}).get("sg_sd_m")
        noise = ts.get("noise_sd_m")
        row["sg_ratio"] = sg / noise if sg is not None and noise else math.nan
        rows.append(row)
    return rows


def fmt(v, digits=3):
    if v is None:
        return "nan"
    if isinstance(v, float) and not math.isfinite(v):
        return "inf" if v > 0 else ("-inf" if v < 0 else "nan")
    return f"{v:.{digits}f}"


def summarise(rows, seconds, campaigns):
    def rms(values):
        a = np.array(values, dtype=float)
        return float(np.sqrt(np.mean(a * a))) if a.size else math.nan

    def finite_max(values):
        a = np.array([math.inf if v is None else abs(v) for v in values], dtype=float)
        return float(np.max(a)) if a.size else math.nan

    bias_z = [r["bias_z"] for r in rows]
    dx_z = [r["dx_z"] for r in rows]
    dy_z = [r["dy_z"] for r in rows]
    f1 = [r["jump_f1"] for r in rows if r["jump_f1"] is not None]
    false_frac = [r["false_jump_frac"] for r in rows if r["false_jump_frac"] is not None]
    sg = [r["sg_ratio"] for r in rows if math.isfinite(r["sg_ratio"])]
    values = {
        "campaigns": str(campaigns),
        "bias_rms_z": fmt(rms(bias_z)),
        "dx_rms_z": fmt(rms(dx_z)),
        "dy_rms_z": fmt(rms(dy_z)),
        "max_abs_z": fmt(finite_max(bias_z + dx_z + dy_z)),
        "bias_max_err_m": fmt(finite_max([r["bias_err_m"] for r in rows]), 4),
        "boresight_max_err_mdeg": fmt(finite_max([r["dx_err_mdeg"] for r in rows] +
                                                 [r["dy_err_mdeg"] for r in rows])),
        "jump_f1_min": fmt(min(f1) if f1 else None),
        "false_jump_frac_max": fmt(max(false_frac) if false_frac else None, 4),
        "sg_ratio_min": fmt(min(sg) if sg else None),
        "sg_ratio_max": fmt(max(sg) if sg else None),
        "seconds": f"{seconds:.0f}",
    }
    return "bench accuracy: " + " ".join(f"{k}={v}" for k, v in values.items())


def print_table(rows, out=sys.stdout):
    head = ("campaign", "scan", "bias_err_m", "bias_z", "dx_err", "dx_z", "dy_err", "dy_z",
            "jumps", "found", "f1", "sg_ratio")
    print("%-10s %-8s %10s %7s %8s %7s %8s %7s %5s %5s %5s %8s" % head, file=out)
    for r in rows:
        print("%-10s %-8s %10s %7s %8s %7s %8s %7s %5d %5d %5s %8s" % (
            os.path.basename(os.path.normpath(os.path.dirname(r["campaign"])))
            if os.path.basename(r["campaign"]) == "campaign" else os.path.basename(r["campaign"]),
            r["scan"], fmt(r["bias_err_m"], 4), fmt(r["bias_z"], 2), fmt(r["dx_err_mdeg"], 2),
            fmt(r["dx_z"], 2), fmt(r["dy_err_mdeg"], 2), fmt(r["dy_z"], 2), r["true_jumps"],
            r["detected_jumps"], fmt(r["jump_f1"], 2), fmt(r["sg_ratio"], 3)), file=out)


def evaluate(pairs, seconds=0.0):
    rows = []
    for campaign, run in pairs:
        rows += scan_rows(campaign, run)
    print_table(rows)
    return summarise(rows, seconds, len(pairs))


def parse_seeds(text):
    seeds = []
    for part in text.split(","):
        if "-" in part:
            lo, hi = part.split("-")
            seeds += list(range(int(lo), int(hi) + 1))
        elif part:
            seeds.append(int(part))
    return seeds


def simulate_and_run(xcal, preset, seed, root, threads):
    """One campaign: xcal simulate, then xcal run --truth. Returns (campaign, run, log)."""
    base = os.path.join(root, f"seed_{seed:03d}")
    campaign, run = os.path.join(base, "campaign"), os.path.join(base, "run")
    os.makedirs(base, exist_ok=True)
    log_path = os.path.join(base, "log.txt")
    with open(log_path, "w") as log:
        for cmd in ([xcal, "simulate", "--preset", preset, "--seed", str(seed), "--out", campaign],
                    [xcal, "run", os.path.join(campaign, "campaign.toml"), "--out", run,
                     "--truth", os.path.join(campaign, "truth.json"), "--no-figures",
                     "--threads", str(threads)]):
            status = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT).returncode
            if status != 0:
                with open(log_path) as f:
                    raise RuntimeError(f"seed {seed}: {' '.join(cmd)} exited {status}:\n"
                                       + f.read()[-2000:])
    # The bulky inputs are not needed for the evaluation: keep truth.json and the report only.
    for sub in ("lidar", "dtm", "ephemeris"):
        shutil.rmtree(os.path.join(campaign, sub), ignore_errors=True)
    return campaign, run


def bench(args):
    t0 = time.monotonic()
    root = args.keep or tempfile.mkdtemp(prefix="xcal_accuracy_")
    os.makedirs(root, exist_ok=True)
    seeds = parse_seeds(args.seeds)
    try:
        with concurrent.futures.ThreadPoolExecutor(max_workers=args.jobs) as pool:
            futures = {pool.submit(simulate_and_run, args.xcal, args.preset, s, root,
                                   args.threads): s for s in seeds}
            pairs = {}
            for future in concurrent.futures.as_completed(futures):
                pairs[futures[future]] = future.result()
                print(f"accuracy: seed {futures[future]} done ({len(pairs)}/{len(seeds)}, "
                      f"{time.monotonic() - t0:.0f} s)", file=sys.stderr, flush=True)
        line = evaluate([pairs[s] for s in seeds], time.monotonic() - t0)
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    print(line)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="mode", required=True)
    ev = sub.add_parser("evaluate", help="compare report.json files with their truth.json")
    ev.add_argument("dirs", nargs="*", help="CAMPAIGN RUN pairs")
    ev.add_argument("--root", help="folder of */campaign + */run pairs")
    be = sub.add_parser("bench", help="simulate, run and evaluate one campaign per seed")
    be.add_argument("--xcal", required=True, help="the xcal executable")
    be.add_argument("--preset", default="hard")
    be.add_argument("--seeds", default="1-24", help="e.g. 1-24 or 1,5,9")
    be.add_argument("--jobs", type=int, default=2, help="campaigns at once")
    be.add_argument("--threads", type=int, default=1, help="xcal run --threads")
    be.add_argument("--keep", help="work in this folder and keep it")
    args = parser.parse_args()
    if args.mode == "bench":
        bench(args)
        return
    if args.root:
        pairs = [(os.path.dirname(t), os.path.join(os.path.dirname(os.path.dirname(t)), "run"))
                 for t in sorted(glob.glob(os.path.join(args.root, "*", "campaign",
                                                        "truth.json")))]
    else:
        if len(args.dirs) % 2:
            parser.error("evaluate needs CAMPAIGN RUN pairs")
        pairs = list(zip(args.dirs[0::2], args.dirs[1::2]))
    if not pairs:
        parser.error("no campaigns to evaluate")
    print(evaluate(pairs))


if __name__ == "__main__":
    main()
