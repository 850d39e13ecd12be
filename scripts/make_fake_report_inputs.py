#!/usr/bin/python3
"""Writes a plausible, seeded `xcal run` output folder (report.json and per-scan tables) so that
scripts/report.py can be developed and tested without the C++ pipeline.

The layout is the one docs/formats.md ("Outputs of xcal run") describes: 2 GNC scans (GNC-1-1, GNC-2-1; about 900
frames of 32x32 windowed pixels, 36 valid returns per frame) and 3 OLA scans (about 100k shots
each), with hillshades, map extents, bin tables and a truth comparison. The numbers follow the
shapes of the OSIRIS-REx Orbital B cross-calibration (GNC noise falling with intensity, a +2.9 m
range jump on GNC-2 frames, few-cm OLA noise) but are not computed by any model.

Usage: make_fake_report_inputs.py OUT [--seed N] [--edge | --orbital-b]
  --edge       also exercises the awkward cases: a failed scan with a reason, null values, a
               scan without hillshade or pixel tables, no truth comparison and no stage timings,
               and empty CSV fields for NaN (the default writes `nan`, as the C++ pipeline does).
  --orbital-b  orbital-b sizes for timing report.py (docs/performance.md): 12 OLA scans of
               200 000 prefit rows and 10 flash scans of 7200 frames with 72 returns each
               (540 000 pixel rows with the no-return ones); about 1 GB, minutes to write.
"""
import argparse
import json
import math
import os
import sys

import numpy as np

C_M_S = 299792458.0
T0_TDB_S = 6.1563e8  # 2019-07-06 or so
BIN_KEYS = ("lo", "hi", "n", "median", "mean", "sd", "p05", "p95")
NAN_TOKEN = "nan"  # what C++ iostreams write; --edge writes empty fields instead


def utc_from_tdb(t_tdb_s):
    """Rough UTC string for labelling only (TDB - UTC ~ 69.184 s in 2019)."""
    import datetime

    j2000 = datetime.datetime(2000, 1, 1, 11, 58, 55, 816000)
    return (j2000 + datetime.timedelta(seconds=t_tdb_s - 69.184 + 64.184)).strftime(
        "%Y-%m-%dT%H:%M:%S.%f")[:-3]


def write_csv(path, header, columns, fmts, nan_token=None):
    """Columns are equal-length arrays; NaN floats are written as nan_token (default
    NAN_TOKEN)."""
    nan_token = NAN_TOKEN if nan_token is None else nan_token
    n = len(columns[0])
    parts = []
    for col, fmt in zip(columns, fmts):
        if fmt == "s":
            parts.append(np.asarray(col, dtype=str))
        else:
            a = np.asarray(col, dtype=float)
            s = np.char.mod(fmt, a)
            s[np.isnan(a)] = nan_token
            parts.append(s)
    lines = [",".join(row) for row in zip(*parts)] if n else []
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write("# written by make_fake_report_inputs.py (fake data)\n")
        f.write(",".join(header) + "\n")
        f.write("\n".join(lines))
        if lines:
            f.write("\n")
    os.replace(tmp, path)


def bins_of(x, y, edges):
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (x >= lo) & (x < hi) & np.isfinite(y)
        v = y[sel]
        if v.size == 0:
            out.append({"lo": float(lo), "hi": float(hi), "n": 0, "median": None, "mean": None,
                        "sd": None, "p05": None, "p95": None})
            continue
        out.append({"lo": float(lo), "hi": float(hi), "n": int(v.size),
                    "median": float(np.median(v)), "mean": float(v.mean()),
                    "sd": float(v.std()), "p05": float(np.percentile(v, 5)),
                    "p95": float(np.percentile(v, 95))})
    return out


def write_bins(path, bins):
    cols = [[b[k] if b[k] is not None else math.nan for b in bins] for k in BIN_KEYS]
    write_csv(path, BIN_KEYS, cols, ["%.6g"] * len(BIN_KEYS))


def fractal_terrain(rng, n, size_m):
    """A rough surface (metres) on an n x n grid with boulders, for the hillshade."""
    kx = np.fft.fftfreq(n)[:, None]
    ky = np.fft.fftfreq(n)[None, :]
    k = np.hypot(kx, ky)
    k[0, 0] = 1.0
    spec = (rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n))) / k ** 1.6
    spec[0, 0] = 0.0
    z = np.real(np.fft.ifft2(spec))
    z *= 1.5 / z.std()
    yy, xx = np.mgrid[0:n, 0:n] * (size_m / n)
    for _ in range(60):
        r = size_m * 0.01 * (1.0 + rng.pareto(2.0))
        r = min(r, size_m * 0.06)
        cx, cy = rng.uniform(0, size_m, 2)
        d2 = (xx - cx) ** 2 + (yy - cy) ** 2
        z += 0.7 * r * np.exp(-d2 / (2 * (r / 1.8) ** 2))
    return z


def hillshade(z, cell_m, az_deg=315.0, alt_deg=45.0):
    gy, gx = np.gradient(z, cell_m)
    slope = np.arctan(np.hypot(gx, gy))
    aspect = np.arctan2(-gx, gy)
    az, alt = math.radians(az_deg), math.radians(alt_deg)
    hs = np.sin(alt) * np.cos(slope) + np.cos(alt) * np.sin(slope) * np.cos(az - aspect)
    return np.clip(255 * (hs - hs.min()) / (np.ptp(hs) + 1e-12), 0, 255).astype(np.uint8)


def write_hillshade(scan_dir, rng, e_min, e_max, n_min, n_max):
    from PIL import Image

    n = 384
    size = max(e_max - e_min, n_max - n_min)
    z = fractal_terrain(rng, n, size)
    img = hillshade(z, size / n)
    Image.fromarray(img, mode="L").save(os.path.join(scan_dir, "hillshade.png"))
    # Make the extent square so the image pixels are square.
    ec, nc = (e_min + e_max) / 2, (n_min + n_max) / 2
    ext = {"e_min_m": ec - size / 2, "e_max_m": ec + size / 2,
           "n_min_m": nc - size / 2, "n_max_m": nc + size / 2}
    with open(os.path.join(scan_dir, "map.json"), "w") as f:
        json.dump(ext, f, indent=1)


def flash_scan(out, rng, scan_id, instrument, t0, n_frames, bias_m, bore_mdeg, jump_m,
               jump_frac, write_pixels=True, write_map=True, grid_cols=6, range0_m=690.0):
    scan_dir = os.path.join(out, "scans", scan_id)
    os.makedirs(scan_dir, exist_ok=True)
    t = t0 + 0.1 * np.arange(n_frames)
    rng_m = range0_m + 25 * np.sin(np.arange(n_frames) / n_frames * 2.5) + rng.normal(0, 0.5)
    jitter = rng.normal(0, 0.25, n_frames)
    jump = np.zeros(n_frames, dtype=int)
    if jump_m:
        # Jumps come in short runs of whole frames.
        starts = rng.choice(n_frames - 3, int(n_frames * jump_frac / 2), replace=False)
        for s in starts:
            jump[s:s + rng.integers(1, 4)] = 1
    # 6x6 valid sub-grid in a 32x32 window plus a few stray no-return pixels.
    rows, cols = np.meshgrid(np.arange(13, 19), np.arange(16 - grid_cols // 2,
                                                          16 + grid_cols - grid_cols // 2),
                             indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    npx = rows.size
    inten = np.clip(rng.normal(700, 300, (n_frames, npx)) + 200 * np.cos(rows / 3.0), 5, 1400)
    sd = np.where(inten > 400, 0.12 + 0.35 * (1400 - inten) / 1000,
                  0.47 * np.exp((400 - inten) / 160))
    terrain = 0.15 * np.sin(np.arange(n_frames)[:, None] / 37.0 + cols[None, :] / 2.0)
    noise = rng.normal(0, 1, (n_frames, npx)) * sd
    outlier = rng.random((n_frames, npx)) < 0.012
    noise[outlier] -= rng.uniform(5, 25, outlier.sum())  # skewed above the surface
    pre = bias_m + jitter[:, None] + terrain + noise + jump_m * jump[:, None]
    # Like run.cpp: jump frames are left out of the fit but get a post-fit residual (which
    # then holds the jump).
    post = pre - bias_m - terrain * 0.3
    status = np.full((n_frames, npx), "valid", dtype="<U16")
    status[outlier] = "outlier_5m"
    stat_rej = (~outlier) & (np.abs(noise) > 3.5 * sd) & (rng.random((n_frames, npx)) < 0.5)
    status[stat_rej] = "statistical"
    # Un-filtered channel: mean over the pixels at or above 500 DN.
    use = inten >= 500
    cnt = np.maximum(use.sum(1), 1)
    frame_res = (pre * use).sum(1) / cnt
    frame_int = (inten * use).sum(1) / cnt
    frame_res[use.sum(1) == 0] = np.nan
    write_csv(os.path.join(scan_dir, "prefit.csv"),
              ["t_tdb_s", "frame", "range_m", "residual_m", "intensity_dn", "jump"],
              [t, np.arange(n_frames), rng_m + frame_res, frame_res, frame_int, jump],
              ["%.6f", "%d", "%.4f", "%.4f", "%.1f", "%d"])
    tables = {"prefit": "prefit.csv"}
    ok = ~np.isnan(frame_res)
    good = ok & (jump == 0)

    if write_pixels:
        fr = np.repeat(np.arange(n_frames), npx)
        # A few no-return rows to exercise empty fields.
        n_nr = n_frames * 3
        nr_fr = np.sort(rng.integers(0, n_frames, n_nr))
        cols_all = [
            np.concatenate([np.repeat(t, npx), t[nr_fr]]),
            np.concatenate([fr, nr_fr]),
            np.concatenate([np.tile(rows, n_frames), rng.integers(0, 32, n_nr)]),
            np.concatenate([np.tile(cols, n_frames), rng.integers(0, 32, n_nr)]),
            np.concatenate([(rng_m[:, None] + pre).ravel(), np.full(n_nr, np.nan)]),
            np.concatenate([inten.ravel(), np.zeros(n_nr)]),
            np.concatenate([pre.ravel(), np.full(n_nr, np.nan)]),
            np.concatenate([post.ravel(), np.full(n_nr, np.nan)]),
            np.concatenate([np.repeat(jump, npx), jump[nr_fr]]),
            np.concatenate([status.ravel(), np.full(n_nr, "no_return")]),
        ]
        order = np.argsort(cols_all[1], kind="stable")
        cols_all = [c[order] for c in cols_all]
        write_csv(os.path.join(scan_dir, "pixels.csv"),
                  ["t_tdb_s", "frame", "row", "col", "range_m", "intensity_dn",
                   "prefit_residual_m", "postfit_residual_m", "jump", "status"],
                  cols_all, ["%.6f", "%d", "%d", "%d", "%.4f", "%.1f", "%.4f", "%.4f", "%d",
                             "s"])
        tables["pixels"] = "pixels.csv"
        valid = (status == "valid") & np.isfinite(post)
        vx = inten[valid]
        vy = post[valid]
        vr = (rng_m[:, None] + pre)[valid]
        ib = bins_of(vx, vy, np.arange(0, 1500, 100))
        rb = bins_of(vr, vy, np.linspace(np.floor(vr.min()), np.ceil(vr.max()), 9))
        write_bins(os.path.join(scan_dir, "intensity_bins.csv"), ib)
        write_bins(os.path.join(scan_dir, "range_bins.csv"), rb)
        tables["intensity_bins"] = "intensity_bins.csv"
        tables["range_bins"] = "range_bins.csv"
    else:
        ib = rb = None

    # Registered cloud: the flash footprint walks along-track.
    valid_px = status == "valid"
    fr_idx = np.nonzero(valid_px)[0]
    px_idx = np.nonzero(valid_px)[1]
    e = (cols[px_idx] - 15.5) * 0.57 + rng.normal(0, 0.2, fr_idx.size) + 8 * np.sin(fr_idx / 300)
    nn = (rows[px_idx] - 15.5) * 0.57 + (fr_idx - n_frames / 2) * 0.05
    p2p = np.nan_to_num(post[valid_px]) * 0.8 + rng.normal(0, 0.05, fr_idx.size)
    write_registered(out, scan_dir, scan_id, e, nn, p2p, tables)
    if write_map:
        write_hillshade(scan_dir, rng, e.min() - 3, e.max() + 3, nn.min() - 3, nn.max() + 3)
        tables["hillshade"] = "hillshade.png"
        tables["map"] = "map.json"

    gres = frame_res[good]
    sg_sd = float(np.std(gres - np.convolve(gres, np.ones(51) / 51, "same")) * 0.98)
    n_px = n_frames * 1024
    n_valid = int((status == "valid").sum())
    mean_range = float(rng_m.mean())
    limit = 0.10 + 0.01 * mean_range
    frames = np.nonzero(jump)[0].tolist()
    scan = {
        "id": scan_id, "instrument": instrument, "kind": "flash", "status": "ok",
        "n_shots": n_px, "n_used": n_valid,
        "rejected": {"no_return": n_px - n_frames * npx, "off_dtm": 0,
                     "outlier_5m": int(outlier.sum()), "statistical": int(stat_rej.sum())},
        "range_to_surface_m": {"min": float(rng_m.min()), "max": float(rng_m.max())},
        "prefit": {"mean_m": float(np.nanmean(frame_res)), "sd_m": float(np.nanstd(frame_res)),
                   "n": int(ok.sum())},
        "precision": {"sg_sd_m": sg_sd, "sg_window": 51, "sg_order": 3, "n": int(good.sum())},
        "registration": {"translation_m": rng.normal(0, 0.3, 3).round(4).tolist(),
                         "rotation_mdeg": rng.normal(0, 2, 3).round(3).tolist(),
                         "iterations": int(rng.integers(6, 20)), "converged": True,
                         "weak_directions": [[0.0, 0.0, 1.0]] if jump_m else [],
                         "median_abs_point_to_plane_m": float(np.median(np.abs(p2p))),
                         "termination": "converged", "message": "translation step below tol"},
        "calibration": {"range_bias_m": bias_m + rng.normal(0, 0.01),
                        "frame_jitter_sd_m": 0.25, "fit": "converged after 7 iterations",
                        "trajectory_from": "OLA scans before and after",
                        "range_bias_sigma_m": 0.012,
                        "boresight_mdeg": (np.array(bore_mdeg) + rng.normal(0, 0.3, 2)).tolist(),
                        "boresight_sigma_mdeg": [0.35, 0.41]},
        "range_jumps": {"count": len(frames), "fraction": len(frames) / n_frames,
                        "size_m": (jump_m + rng.normal(0, 0.02)) if frames else None,
                        "size_sigma_m": 0.03 if frames else None, "frames": frames},
        "requirement": {"limit_3sigma_m": limit,
                        "mean_error_ok": abs(bias_m) < limit, "variation_ok": 3 * sg_sd < limit},
        "tables": tables,
        "t_start_tdb_s": float(t[0]), "t_end_tdb_s": float(t[-1]),
        "utc_start": utc_from_tdb(t[0]),
    }
    if ib is not None:
        scan["residuals_vs_intensity"] = ib
        scan["residuals_vs_range"] = rb
    return scan


def write_registered(out, scan_dir, scan_id, e, nn, p2p, tables):
    x = 200 + e
    y = 80 + nn
    z = 30 + 0.1 * e
    write_csv(os.path.join(scan_dir, "registered.csv"),
              ["x_A_m", "y_A_m", "z_A_m", "map_e_m", "map_n_m", "point_to_plane_m"],
              [x, y, z, e, nn, p2p], ["%.4f"] * 6)
    tables["registered_csv"] = "registered.csv"
    # A tiny valid binary PLY so that the file exists (not read by the report).
    with open(os.path.join(scan_dir, "registered.ply"), "wb") as f:
        f.write(b"ply\nformat binary_little_endian 1.0\nelement vertex %d\n"
                b"property double x\nproperty double y\nproperty double z\nend_header\n"
                % len(x))
        f.write(np.column_stack([x, y, z]).astype("<f8").tobytes())
    tables["registered_ply"] = "registered.ply"


def ola_scan(out, rng, scan_id, t0, n_shots, range0_m=700.0):
    scan_dir = os.path.join(out, "scans", scan_id)
    os.makedirs(scan_dir, exist_ok=True)
    dur = 324.0
    t = t0 + np.sort(rng.uniform(0, dur, n_shots))
    # Raster: fast azimuth sweep, slow elevation steps; +-5 deg at ~700 m.
    ph = t - t0
    az = 5 * np.sin(2 * np.pi * ph / 1.3)
    el = -5 + 10 * ph / dur
    rng_m = range0_m + 15 * np.sin(np.radians(az) * 6) + 10 * el / 5 + rng.normal(0, 0.5, n_shots)
    noise = rng.normal(0, 0.03, n_shots) + rng.normal(0, 0.0125, n_shots)
    bad = rng.random(n_shots) < 0.002
    noise[bad] += rng.normal(0, 0.5, bad.sum())
    drift = 0.02 * np.sin(ph / 60)
    tc = rng.normal(0, 0.25, 3).round(4)
    res = noise + drift + 0.3 * tc[2]  # a-priori trajectory: the correction's radial part
    res_corr = noise + drift
    res_corr[rng.random(n_shots) < 0.001] = np.nan  # written as an empty field, as run.cpp does
    inten = np.clip(rng.normal(900, 150, n_shots), 100, 2000)
    write_csv(os.path.join(scan_dir, "prefit.csv"),
              ["t_tdb_s", "frame", "range_m", "residual_m", "intensity_dn", "jump",
               "residual_corrected_m"],
              [t, np.arange(n_shots), rng_m, res, inten, np.zeros(n_shots), res_corr],
              ["%.6f", "%d", "%.4f", "%.5f", "%.1f", "%d", "%.5f"], nan_token="")
    tables = {"prefit": "prefit.csv"}
    e = rng_m * np.radians(az)
    nn = rng_m * np.radians(el)
    p2p = rng.normal(0, 0.025, n_shots) + 0.3 * bad * rng.normal(0, 1, n_shots)
    k = max(1, n_shots // 40000)  # like run.cpp: OLA clouds keep every k-th point, <= 40 000
    write_registered(out, scan_dir, scan_id, e[::k], nn[::k], p2p[::k], tables)
    write_hillshade(scan_dir, rng, e.min(), e.max(), nn.min(), nn.max())
    tables["hillshade"] = "hillshade.png"
    tables["map"] = "map.json"
    rb = bins_of(rng_m, res_corr, np.arange(np.floor(rng_m.min() / 5) * 5, rng_m.max() + 5, 5))
    write_bins(os.path.join(scan_dir, "range_bins.csv"), rb)
    tables["range_bins"] = "range_bins.csv"
    n_read = int(n_shots * 1.04)
    mean_range = float(rng_m.mean())
    limit = 0.10 + 0.01 * mean_range
    return {
        "id": scan_id, "instrument": "OLA", "kind": "scanning", "status": "ok",
        "n_shots": n_read, "n_used": n_shots,
        "rejected": {"no_return": n_read - n_shots - 40, "off_dtm": 12, "outlier_5m": 3,
                     "statistical": 25},
        "range_to_surface_m": {"min": float(rng_m.min()), "max": float(rng_m.max())},
        "prefit": {"mean_m": float(res.mean()), "sd_m": float(res.std())},
        "precision": {"sg_sd_m": float(0.98 * np.std(noise[~bad])), "sg_window": 51,
                      "sg_order": 3, "n": n_shots},
        "registration": {"translation_m": rng.normal(0, 0.2, 3).round(4).tolist(),
                         "rotation_mdeg": rng.normal(0, 0.5, 3).round(3).tolist(),
                         "iterations": int(rng.integers(4, 12)), "converged": True,
                         "weak_directions": [],
                         "median_abs_point_to_plane_m": float(np.median(np.abs(p2p)))},
        "calibration": {"range_bias_m": 0.0, "range_bias_sigma_m": 0.0,
                        "boresight_mdeg": [0.0, 0.0], "boresight_sigma_mdeg": [0.0, 0.0],
                        "trajectory_correction_m": tc.tolist(),
                        "trajectory_correction_sigma_m": [0.004, 0.006, 0.002],
                        "trajectory_correction_rate_m_s": rng.normal(0, 5e-7, 3).tolist(),
                        "trajectory_correction_epoch_tdb_s": float(t0 + dur / 2),
                        "trajectory_correction_frame": "N",
                        "trajectory_fit": "converged after 3 iterations (fake)"},
        "range_jumps": {"count": 0, "fraction": 0.0, "size_m": None, "size_sigma_m": None,
                        "frames": []},
        "requirement": {"limit_3sigma_m": limit, "mean_error_ok": True, "variation_ok": True},
        "tables": tables,
        "t_start_tdb_s": float(t[0]), "t_end_tdb_s": float(t[-1]),
        "utc_start": utc_from_tdb(t[0]),
        "residuals_vs_range": rb,
    }


def instrument_summary(name, scans):
    mine = [s for s in scans if s["instrument"] == name and s["status"] == "ok"]
    if not mine:
        return {"name": name, "range_bias_m": None, "range_bias_sigma_m": None,
                "boresight_mdeg": [None, None], "boresight_sigma_mdeg": [None, None],
                "sg_sd_m_max": None, "range_jumps": {"count": 0, "size_m": None}}
    b = np.array([s["calibration"]["range_bias_m"] for s in mine])
    bs = np.array([s["calibration"]["range_bias_sigma_m"] for s in mine])
    bo = np.array([s["calibration"]["boresight_mdeg"] for s in mine])
    bos = np.array([s["calibration"]["boresight_sigma_mdeg"] for s in mine])
    if name == "OLA":
        return {"name": name, "range_bias_m": 0.0, "range_bias_sigma_m": 0.0,
                "boresight_mdeg": [0.0, 0.0], "boresight_sigma_mdeg": [0.0, 0.0],
                "reference": True,
                "sg_sd_m_max": max(s["precision"]["sg_sd_m"] for s in mine),
                "range_jumps": {"count": 0, "size_m": None}}
    w = 1 / bs ** 2
    wo = 1 / bos ** 2
    jumps = sum(s["range_jumps"]["count"] for s in mine)
    sizes = [s["range_jumps"]["size_m"] for s in mine if s["range_jumps"]["size_m"] is not None]
    return {"name": name, "range_bias_m": float((b * w).sum() / w.sum()),
            "range_bias_sigma_m": float(1 / math.sqrt(w.sum())),
            "boresight_mdeg": ((bo * wo).sum(0) / wo.sum(0)).tolist(),
            "boresight_sigma_mdeg": (1 / np.sqrt(wo.sum(0))).tolist(),
            "sg_sd_m_max": max(s["precision"]["sg_sd_m"] for s in mine),
            "range_jumps": {"count": jumps, "size_m": float(np.mean(sizes)) if sizes else None}}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--edge", action="store_true")
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--ola-shots", type=int, default=100000)
    ap.add_argument("--orbital-b", action="store_true",
                    help="orbital-b sizes, for timing report.py: 12 OLA scans of 200 000 prefit "
                         "rows, 10 flash scans of 7200 frames with 72 returns each (518 400 "
                         "pixel rows)")
    a = ap.parse_args()
    global NAN_TOKEN
    if a.edge:
        NAN_TOKEN = ""
    rng = np.random.default_rng(a.seed)
    os.makedirs(os.path.join(a.out, "scans"), exist_ok=True)
    truth = {"GNC-1": (0.42, [4.1, -2.7], 0.0), "GNC-2": (-0.35, [-3.0, 5.2], 2.9)}
    if a.orbital_b:
        scans = []
        for k in range(12):
            t0 = T0_TDB_S + 3600.0 * k
            scans.append(ola_scan(a.out, rng, "OLA-%02d" % (k + 1), t0, 200000,
                                  range0_m=650.0 + 30.0 * k))
            if k < 10:
                inst = "GNC-1" if k % 2 == 0 else "GNC-2"
                scans.append(flash_scan(a.out, rng, "%s-%d" % (inst, k // 2 + 1), inst,
                                        t0 + 1200.0, 7200, *truth[inst],
                                        0.04 if inst == "GNC-2" else 0.0, grid_cols=12,
                                        range0_m=660.0 + 30.0 * k))
            print("scan %d of 12" % (k + 1), file=sys.stderr)
    else:
        scans = None
    scans = scans or [
        ola_scan(a.out, rng, "OLA-01", T0_TDB_S, a.ola_shots),
        flash_scan(a.out, rng, "GNC-1-1", "GNC-1", T0_TDB_S + 400, a.frames, *truth["GNC-1"],
                   0.0),
        ola_scan(a.out, rng, "OLA-02", T0_TDB_S + 1074, a.ola_shots),
        flash_scan(a.out, rng, "GNC-2-1", "GNC-2", T0_TDB_S + 1474, a.frames, *truth["GNC-2"],
                   0.04, write_pixels=not a.edge, write_map=not a.edge),
        ola_scan(a.out, rng, "OLA-03", T0_TDB_S + 2148, a.ola_shots),
    ]
    if a.edge:
        scans.insert(4, {
            "id": "GNC-2-2", "instrument": "GNC-2", "kind": "flash", "status": "failed",
            "reason": "too few returns: 14 valid pixels in 900 frames (need at least 500)",
            "n_shots": 921600, "n_used": 14,
            "rejected": {"no_return": 921586, "off_dtm": 0, "outlier_5m": 0, "statistical": 0},
            "range_to_surface_m": {"min": None, "max": None},
            "prefit": {"mean_m": None, "sd_m": None, "n": 3},
            "precision": {"sg_sd_m": None, "sg_window": 51, "sg_order": 3},
            "registration": None, "calibration": None, "range_jumps": None,
            "requirement": {"limit_3sigma_m": None, "mean_error_ok": None, "variation_ok": None},
            "tables": {}, "t_start_tdb_s": T0_TDB_S + 3000.0, "t_end_tdb_s": None,
            "utc_start": None,
        })
    instruments = [instrument_summary(n, scans) for n in ("GNC-1", "GNC-2", "OLA")]
    if a.edge:
        scans[1]["calibration"]["boresight_sigma_mdeg"] = [None, 0.4]
        scans[1]["range_jumps"]["size_m"] = None
        instruments[0]["range_bias_sigma_m"] = None
    report = {"format": "xcal-report", "version": 1, "campaign": "fake-orbital-b",
              "xcal_version": "0.1.0", "generated_utc": "2026-12-13T09:00:00Z",
              "scans": scans, "instruments": instruments}
    if not a.edge:
        report["stages_s"] = {"decode": 1.21, "prefit": 3.52, "trajectory": 0.84,
                              "registration": 6.40, "estimation": 2.11, "outputs": 1.30,
                              "total_before_report": 15.5}
        report["warnings"] = ["OLA-02: 12 shots off the DTM (fake warning)"]
        tc = {}
        for inst in instruments:
            n = inst["name"]
            tb, tbo = (truth[n][0], truth[n][1]) if n in truth else (0.0, [0.0, 0.0])
            tc[n] = {
                "range_bias_m": {"estimate": inst["range_bias_m"], "truth": tb,
                                 "error": inst["range_bias_m"] - tb},
                "boresight_mdeg": {"estimate": inst["boresight_mdeg"], "truth": tbo,
                                   "error": [e - t for e, t in zip(inst["boresight_mdeg"], tbo)]},
            }
        report["truth_comparison"] = {
            "instruments": tc,
            "scans": {sc["id"]: {"noise_sd_m": sc["precision"]["sg_sd_m"] / 0.98,
                                 "sg_sd_m": sc["precision"]["sg_sd_m"]} for sc in scans}}
    tmp = os.path.join(a.out, "report.json.tmp")
    with open(tmp, "w") as f:
        json.dump(report, f, indent=1, allow_nan=False)
    os.replace(tmp, os.path.join(a.out, "report.json"))
    print(os.path.join(a.out, "report.json"))


if __name__ == "__main__":
    sys.exit(main())
