"""xcal from Python: campaigns, shot tables as numpy arrays, the ray-traced model, runs and their
reports as objects (docs/python.md).

    import xcal
    c = xcal.load_campaign("campaign.toml")
    shots = c.shots("GNC-1-1")                  # numpy arrays: t_emit_tdb_s, range_m, los_L, ...
    m = c.ranges("GNC-1", shots.t_emit_tdb_s[:100], shots.los_L[:100])
    report = xcal.run("campaign.toml", "out")   # or xcal.read_report("out")
    report.instrument("GNC-1").range_bias_m
"""

import json
import os
from types import SimpleNamespace

import numpy as np

from ._xcal import InputError, Model
from ._xcal import run as _run

__all__ = ["Campaign", "InputError", "Report", "Scan", "load_campaign", "read_report", "run"]


def _objects(value):
    """JSON values as objects: dicts become namespaces (attributes), lists stay lists."""
    if isinstance(value, dict):
        return SimpleNamespace(**{k.replace("-", "_"): _objects(v) for k, v in value.items()})
    if isinstance(value, list):
        return [_objects(v) for v in value]
    return value


class Campaign:
    """A campaign.toml read and checked, with its world and DTM loaded for the model."""

    def __init__(self, path):
        self._model = Model(os.fspath(path))
        d = self._model.campaign()
        self.path = d["path"]
        self.name = d["name"]
        self.instruments = [SimpleNamespace(**i) for i in d["instruments"]]
        self.scans = [SimpleNamespace(**s) for s in d["scans"]]

    def shots(self, scan_id):
        """The scan's shots as decoded (arrays of one row per shot; status as codes, with
        status_names[code] the report's names)."""
        return SimpleNamespace(**self._model.shots(scan_id))

    def ranges(self, instrument, t_emit_tdb_s, los_L, range_bias_m=None, boresight_mdeg=None):
        """The ray-traced model of shots (range_m, tau_down_s, tau_up_s, point_A_m, partials
        d_range_d_dx/dy_m_per_rad, status) with the instrument's a-priori geometry, or the range
        bias and boresight given."""
        t = np.ascontiguousarray(t_emit_tdb_s, dtype=np.float64)
        u = np.ascontiguousarray(los_L, dtype=np.float64).reshape(-1, 3)
        return SimpleNamespace(
            **self._model.ranges(instrument, t, u, range_bias_m,
                                 None if boresight_mdeg is None else list(boresight_mdeg)))


def load_campaign(path):
    return Campaign(path)


class Scan:
    """One scan of a report: its report.json entry as attributes, its tables as arrays."""

    def __init__(self, entry, out_dir):
        self.raw = entry
        self._out = out_dir
        for k, v in entry.items():
            setattr(self, k, _objects(v))

    def table(self, name):
        """OUT/scans/<id>/<name>.csv as a numpy structured array (columns by name)."""
        path = os.path.join(self._out, "scans", self.raw["id"], name + ".csv")
        return np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")

    def __repr__(self):
        return f"Scan({self.raw['id']!r}, {self.raw.get('status')!r})"


class Report:
    """A run's report.json as objects: scans, instruments, warnings; raw is the JSON."""

    def __init__(self, report_path, exit_status=None):
        with open(report_path) as f:
            self.raw = json.load(f)
        self.path = report_path
        self.out_dir = os.path.dirname(os.path.abspath(report_path))
        self.exit_status = exit_status
        self.campaign = self.raw.get("campaign")
        self.scans = [Scan(s, self.out_dir) for s in self.raw.get("scans", [])]
        self.instruments = [_objects(i) for i in self.raw.get("instruments", [])]
        self.warnings = self.raw.get("warnings", [])

    def scan(self, scan_id):
        for s in self.scans:
            if s.raw["id"] == scan_id:
                return s
        raise KeyError(scan_id)

    def instrument(self, name):
        for i in self.instruments:
            if i.name == name:
                return i
        raise KeyError(name)


def read_report(path):
    """A report from OUT (the folder) or OUT/report.json."""
    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, "report.json")
    return Report(path)


def run(campaign_path, out_dir, threads=0, figures=False, truth=None, write_calibrated=None):
    """`xcal run`: returns the Report (exit_status 0 done, 2 some scan's input was bad, 1 an
    internal failure; errors and warnings in report.warnings and the result's errors)."""
    s = _run(os.fspath(campaign_path), os.fspath(out_dir), threads, figures,
             os.fspath(truth) if truth else "", os.fspath(write_calibrated) if write_calibrated else "")
    if not s["report_json"] or not os.path.exists(s["report_json"]):
        raise RuntimeError("xcal run wrote no report: " + "; ".join(s["errors"]))
    r = Report(s["report_json"], s["exit_status"])
    r.errors = s["errors"]
    return r
