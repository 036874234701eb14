"""capture-plan command line: plan file with exactly the documented keys; clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from capture_planner.cli import main
from capture_planner.core.plan import CAPTURE_KEYS, PLAN_KEYS, SUMMARY_KEYS, Plan

ROOT = Path(__file__).resolve().parents[1]


def test_nominal_plan_file(tmp_path, capsys):
    out = tmp_path / "plan.json"
    rc = main(["--config", str(ROOT / "config" / "paper_cube_base.yaml"), "--samples", "0",
               "--output", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert set(doc) == set(PLAN_KEYS)
    assert set(doc["capture"]) == set(CAPTURE_KEYS)
    assert set(doc["summary"]) == set(SUMMARY_KEYS)
    k = len(doc["t"])
    for key in ("theta", "theta_dot", "theta_ddot", "tau", "base_pose", "end_effector"):
        assert len(doc[key]) == k
    assert doc["tau_interpolation"] in ("zoh", "linear")
    assert doc["summary"]["status"] == "ok" and doc["summary"]["samples"] == 0
    assert abs(doc["capture"]["t_f"] - doc["t"][-1]) < 1e-9
    assert np.allclose(doc["end_effector"][-1], doc["capture"]["grasp_position"][:2], atol=1e-4)
    plan = Plan.load(out)
    assert plan.ok and plan.theta.shape == (k, 2)
    assert "plan: ok" in capsys.readouterr().out


def test_bad_config_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    planner: {intervalz: 3}\n")
    assert main(["--config", str(bad), "--samples", "0"]) == 2
    err = capsys.readouterr().err
    assert "planner.intervalz" in err and "unknown key" in err
    assert main(["--config", str(tmp_path / "missing.yaml")]) == 2
    assert "not found" in capsys.readouterr().err
