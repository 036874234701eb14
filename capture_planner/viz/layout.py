"""The Foxglove layout of the capture suite (``config/foxglove_layout.json``), built with the
SDK's ``foxglove.layouts``: a 3-D panel on ``world`` with ``/visualization/scene`` (the live frame
transforms are picked up by the panel itself), plots of the base attitude change, the base
reaction torque, the joint torques with their limits, and the diagnostics.

The attitude change (angle between the base attitude now and at the first odometry message,
2 acos |q0 . q| as ``core.world`` computes it) and the torque limits (the robot's URDF efforts,
from the scenario) are user scripts of the layout, since a plot draws message fields only.

Regenerate the committed file with::

    python -m capture_planner.viz.layout --config config/paper_table1.yaml \
        --out config/foxglove_layout.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from capture_planner.core.config import Scenario, load_scenario
from capture_planner.core.model import model_from_scenario

SCENE_TOPIC = "/visualization/scene"
ATTITUDE_TOPIC = "/studio_script/base_attitude_change"
LIMITS_TOPIC = "/studio_script/joint_torque_limits"

_ATTITUDE_SCRIPT = """\
// Base attitude change [rad]: the angle between the base attitude now and at the first
// /base/odom message, 2 acos |q0 . q| (as the simulator reports it).
import { Input } from "./types.ts";

type Output = { attitude_change: number };

export const inputs = ["/base/odom"];
export const output = "%(output)s";

let q0: { x: number; y: number; z: number; w: number } | undefined;

export default function script(event: Input<"/base/odom">): Output {
  const q = event.message.pose.pose.orientation;
  if (q0 === undefined) {
    q0 = { x: q.x, y: q.y, z: q.z, w: q.w };
  }
  const dot = Math.abs(q0.x * q.x + q0.y * q.y + q0.z * q.z + q0.w * q.w);
  return { attitude_change: 2 * Math.acos(Math.min(1, dot)) };
}
"""

_LIMITS_SCRIPT = """\
// Joint torque limits [N m] of the robot (URDF <limit effort>), one sample per joint state, so
// the torque plot draws them next to the applied torques.
import { Input } from "./types.ts";

type Output = { upper: number[]; lower: number[] };

export const inputs = ["/joint_states"];
export const output = "%(output)s";

const EFFORT_LIMITS: number[] = %(limits)s;

export default function script(event: Input<"/joint_states">): Output {
  return { upper: EFFORT_LIMITS, lower: EFFORT_LIMITS.map((x) => -x) };
}
"""


def build_layout(scenario: Scenario) -> object:
    """The layout (``foxglove.layouts.Layout``) for the scenario's robot."""
    import foxglove.layouts as fl

    model = model_from_scenario(scenario)
    names = model.joint_names
    limits = [float(e) if np.isfinite(e) else 0.0 for e in model.effort]
    three_d = fl.ThreeDeePanel(title="Capture scene (world)", config=fl.ThreeDeeConfig(
        follow_tf="world", fixed_frame="world", follow_mode="follow-none",
        topics={SCENE_TOPIC: fl.BaseRendererRosMarkerTopicSettings(visible=True)},
        layers={"grid": fl.BaseRendererGridLayerSettings(visible=True)}))
    attitude = fl.PlotPanel(title="Base attitude change [rad]", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"{ATTITUDE_TOPIC}.attitude_change", label="attitude change",
                      timestamp_method="receiveTime")]))
    axes = ("z",) if model.planar else ("x", "y", "z")
    reaction = fl.PlotPanel(title="Base reaction torque [N m] (Eq. 13)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"/base/reaction_wrench.wrench.torque.{a}", label=f"tau_{a}",
                             timestamp_method="headerStamp") for a in axes]))
    torque_series = [fl.PlotSeries(value=f"/joint_states.effort[{i}]", label=f"{n} applied",
                                   timestamp_method="headerStamp") for i, n in enumerate(names)]
    for i, n in enumerate(names):
        for side in ("upper", "lower"):
            torque_series.append(fl.PlotSeries(value=f"{LIMITS_TOPIC}.{side}[{i}]",
                                               label=f"{n} limit", line_style="dashed",
                                               timestamp_method="receiveTime"))
    torques = fl.PlotPanel(title="Joint torques with limits [N m]",
                           config=fl.PlotConfig(paths=torque_series))
    diagnostics = fl.DiagnosticsSummaryPanel(config=fl.DiagnosticsSummaryConfig(
        topic_to_render="/diagnostics", sort_by_level=True))
    plots = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=attitude), fl.SplitItem(content=reaction),
        fl.SplitItem(content=torques), fl.SplitItem(content=diagnostics)])
    return fl.Layout(
        content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=2, content=plots)]),
        user_scripts={
            "base_attitude_change": fl.UserScript(
                name="Base attitude change", source_code=_ATTITUDE_SCRIPT % {"output": ATTITUDE_TOPIC}),
            "joint_torque_limits": fl.UserScript(
                name="Joint torque limits", source_code=_LIMITS_SCRIPT % {
                    "output": LIMITS_TOPIC, "limits": json.dumps(limits)}),
        })


def layout_json(scenario: Scenario) -> str:
    """The layout as indented JSON text (what the committed file holds)."""
    return json.dumps(json.loads(build_layout(scenario).to_json()), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m capture_planner.viz.layout",
                                description="write the Foxglove layout of a scenario")
    p.add_argument("--config", default="config/paper_table1.yaml", help="scenario file")
    p.add_argument("--out", default="config/foxglove_layout.json", help="layout file to write")
    args = p.parse_args(argv)
    Path(args.out).write_text(layout_json(load_scenario(args.config)))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
