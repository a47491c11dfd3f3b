"""The Foxglove layout shipped with the GCS (``gcs/live/foxglove_layout.json``), built with the
SDK's `foxglove.layouts` on the topics of `gcs.live.topics`: a 3D panel in the mocap world
(``enu``) with the frames, the mocap and PX4 poses, the desired path and U_j strips and the
trial labels; plots of the estimate's gaps, e_pos per trial and the setpoint against mocap; the
phase over time; the log of events. Foxglove: Layouts > Import from file.

    python -m gcs.live.layout [OUT.json]   (default: the shipped file)
"""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["LAYOUT_PATH", "build_layout"]

LAYOUT_PATH = Path(__file__).with_name("foxglove_layout.json")


def build_layout() -> str:
    """The layout as Foxglove's JSON (one line)."""
    import foxglove.layouts as fl

    pose = fl.BaseRendererPoseTopicSettings
    scene = fl.BaseRendererSceneUpdateTopicSettings
    three = fl.ThreeDeePanel(config=fl.ThreeDeeConfig(
        follow_tf="enu", fixed_frame="enu", follow_mode="follow-none",
        topics={
            "/mocap/pose_ned": pose(visible=True, type="axis", axis_scale=0.3),
            "/px4/pose_ned": pose(visible=True, type="arrow", color="#4aa3ff"),
            "/mocap/pose_enu": pose(visible=False),
            "/trial/desired": scene(visible=True),
            "/trial/input": scene(visible=True),
            "/trial/boundary": scene(visible=True),
        },
    ))  # fmt: skip

    def plot(*series: tuple[str, str]) -> fl.PlotPanel:
        return fl.PlotPanel(config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=v, label=lab) for v, lab in series],
        ))  # fmt: skip

    gaps = plot(("/px4/gaps.position_m", "position gap [m]"),
                ("/px4/gaps.attitude_deg", "attitude gap [deg]"))  # fmt: skip
    e_pos = plot(("/trial/e_pos.e_pos", "e_pos [m]"))
    track = plot(("/setpoint/position.point.x", "setpoint n [m]"),
                 ("/mocap/pose_ned.pose.position.x", "mocap n [m]"),
                 ("/setpoint/position.point.y", "setpoint e [m]"),
                 ("/mocap/pose_ned.pose.position.y", "mocap e [m]"))  # fmt: skip
    phase = fl.StateTransitionsPanel(config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value="/trial/phase.phase", label="phase")],
    ))  # fmt: skip
    logs = fl.LogPanel(config=fl.LogConfig(topic_to_render="/rosout"))

    def split(direction: str, *items: tuple[float, object]) -> fl.SplitContainer:
        return fl.SplitContainer(direction=direction, items=[
            fl.SplitItem(proportion=p, content=c) for p, c in items
        ])  # fmt: skip

    right = split("column", (1, gaps), (1, e_pos), (1, track))
    left = split("column", (3, three), (1, phase), (1, logs))
    return fl.Layout(content=split("row", (3, left), (2, right))).to_json()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else LAYOUT_PATH
    out.write_text(build_layout() + "\n")
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
