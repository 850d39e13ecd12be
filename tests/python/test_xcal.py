"""The Python package xcal (docs/python.md) on a simulated quick campaign: campaign and shots,
the model against its finite differences and the simulated bias, a run and its report objects,
and the docs' Figure 12 example. Run by ctest with PYTHONPATH=build/python."""

import json
import math
import os
import subprocess

import numpy as np
import pytest

import xcal

BUILD = os.environ["XCAL_BINARY_DIR"]
SOURCE = os.environ["XCAL_SOURCE_DIR"]


@pytest.fixture(scope="session")
def campaign_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("quick")
    subprocess.run([os.path.join(BUILD, "pipelines", "xcal"), "simulate", "--preset", "quick",
                    "--seed", "5", "--out", str(d), "--quiet"], check=True)
    return d


@pytest.fixture(scope="session")
def truth(campaign_dir):
    with open(campaign_dir / "truth.json") as f:
        return json.load(f)


@pytest.fixture(scope="session")
def report(campaign_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "out"
    return xcal.run(campaign_dir / "campaign.toml", out, threads=2,
                    truth=campaign_dir / "truth.json")


def test_campaign_lists_instruments_and_scans(campaign_dir):
    c = xcal.load_campaign(campaign_dir / "campaign.toml")
    assert [i.name for i in c.instruments] == ["OLA", "GNC-1", "GNC-2"]
    assert [s.id for s in c.scans] == ["OLA-01", "GNC-1-1", "OLA-02", "GNC-2-1", "OLA-03"]
    assert c.scans[1].frames and c.scans[1].activity == "cross-calibration"


def test_bad_campaign_names_the_file_and_line():
    bad = os.path.join(SOURCE, "fixtures", "bad_campaigns", "unknown_key.toml")
    with pytest.raises(xcal.InputError) as e:
        xcal.load_campaign(bad)
    assert bad in str(e.value) and "(line 10)" in str(e.value)


def test_shots_are_numpy_arrays_one_row_per_pixel_sample(campaign_dir):
    c = xcal.load_campaign(campaign_dir / "campaign.toml")
    s = c.shots("GNC-1-1")
    n = len(s.t_emit_tdb_s)
    assert n == 1500 * 32 * 32
    assert s.los_L.shape == (n, 3) and s.range_m.shape == (n,)
    assert np.allclose(np.linalg.norm(s.los_L, axis=1), 1.0, atol=1e-12)
    assert np.all(np.diff(s.t_emit_tdb_s) >= 0.0)
    valid = s.status == s.status_names.index("valid")
    assert 0 < valid.sum() < n


def test_model_partials_match_finite_differences_and_residuals_the_bias(campaign_dir, truth):
    c = xcal.load_campaign(campaign_dir / "campaign.toml")
    s = c.shots("GNC-1-1")
    valid = np.flatnonzero(s.status == s.status_names.index("valid"))[::40]
    t, u = s.t_emit_tdb_s[valid], s.los_L[valid]
    m = c.ranges("GNC-1", t, u)
    ok = m.status == s.status_names.index("valid")
    assert ok.mean() > 0.9
    # Measured minus modelled: the simulated range bias plus noise, outliers, jitter and the
    # trajectory error (< 0.5 m): the median is within 0.6 m of the truth.
    resid = s.range_m[valid][ok] - m.range_m[ok]
    assert abs(np.median(resid) - truth["instruments"]["GNC-1"]["range_bias_m"]) < 0.6
    # The boresight partials against a central difference of +-0.5 mdeg (metres per radian).
    step = 0.5
    b0 = c.instruments[1].boresight_mdeg
    plus = c.ranges("GNC-1", t, u, boresight_mdeg=[b0[0] + step, b0[1]])
    minus = c.ranges("GNC-1", t, u, boresight_mdeg=[b0[0] - step, b0[1]])
    fd = (plus.range_m - minus.range_m) / (2 * step * math.pi / 180e3)
    both = ok & (plus.status == 0) & (minus.status == 0)
    # Facet edges make single differences jump: compare the medians of the ratio.
    ratio = fd[both] / m.d_range_d_dx_m_per_rad[both]
    assert abs(np.median(ratio) - 1.0) < 0.05


def test_run_returns_report_objects_within_sigma_of_the_truth(report, truth):
    assert report.exit_status == 0
    for name in ("GNC-1", "GNC-2"):
        i = report.instrument(name)
        err = i.range_bias_m - truth["instruments"][name]["range_bias_m"]
        assert abs(err) < 4 * i.range_bias_sigma_m
    s = report.scan("GNC-1-1")
    assert s.status == "ok" and s.calibration.range_bias_sigma_m > 0
    assert report.scan("OLA-01").kind == "scanning"
    assert xcal.read_report(report.out_dir).scan("GNC-2-1").range_jumps.count > 0


def test_figure_12_example_of_the_docs(report):
    # docs/python.md: residual against intensity, binned medians.
    px = report.scan("GNC-1-1").table("pixels")
    ok = px["status"] == "valid"
    edges = np.arange(0, 1500, 100)
    which = np.digitize(px["intensity_dn"][ok], edges)
    medians = [np.median(px["postfit_residual_m"][ok][which == k]) for k in np.unique(which)]
    assert len(medians) >= 5 and np.all(np.isfinite(medians))
    # The post-fit residual has no bias left: its overall median is within 5 cm of 0.
    assert abs(np.median(px["postfit_residual_m"][ok])) < 0.05
