"""The shipped Foxglove layout (docs/foxglove-layout.json): the thesis's display, ch. 8 Fig. 63.

Top: the camera video, the potential map with the robot, its path, the believed obstacles
and ball (and the simulator's truth) seen from above, the behaviour over time. Bottom: the
readings table and the fuzzy weights, the fused distance and σ over time, the agent table.
Built with foxglove-sdk's layout classes so the file follows Foxglove's layout format;
``python -m pneurob.viz.layout docs/foxglove-layout.json`` writes it again.
"""

from __future__ import annotations

import json
import sys

import foxglove.layouts as fl

TARGET, OBSTACLE = "#ff8c00", "#00c8e6"


def _plot(title: str, series: list[tuple[str, str, str]]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=path, label=label, color=colour, timestamp_method="receiveTime")
        for path, label, colour in series]))


def build_layout() -> fl.Layout:
    camera = fl.ImagePanel(title="camera", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic="/viz/camera")))
    scene = fl.ThreeDeePanel(title="potential map and path", config=fl.ThreeDeeConfig(
        fixed_frame="odom", follow_tf="robot",
        camera_state=fl.ThreeDeeCameraState(distance=6.0, perspective=False, phi=0.0,
                                            target_offset=(0.0, 0.0, 0.0), theta_offset=0.0),
        topics={
            "/viz/map": fl.BaseRendererGridTopicSettings(visible=True, color_mode="rgba-fields",
                                                         frame_locked=True),
            "/viz/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        }))
    behaviour = fl.StateTransitionsPanel(title="behaviour", config=fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value="/viz/behaviour.planner", label="planner"),
        fl.StateTransitionsSeries(value="/viz/behaviour.behaviour", label="behaviour"),
        fl.StateTransitionsSeries(value="/viz/behaviour.motion", label="motion"),
        fl.StateTransitionsSeries(value="/viz/behaviour.camera", label="camera"),
    ], show_legend=True))
    estop = fl.IndicatorPanel(title="e-stop", config=fl.IndicatorConfig(
        path="/viz/behaviour.estop", style="background", fallback_color="#2e7d32",
        fallback_label="released",
        rules=[fl.IndicatorRule(raw_value="true", operator="=", color="#c62828", label="E-STOP")]))
    pose = fl.RawMessagesPanel(title="pose and moves", config=fl.RawMessagesConfig(
        topic_path="/viz/behaviour", expansion="all"))
    readings = fl.TablePanel(title="abstract sensors and fused outputs",
                             config=fl.TableConfig(topic_path="/viz/readings.rows"))
    weights = fl.TablePanel(title="fuzzy weights K",
                            config=fl.TableConfig(topic_path="/viz/readings.weights"))
    distance = _plot("fused distance [m]", [
        ("/viz/fused.target_distance", "target", TARGET),
        ("/viz/fused.obstacle_distance", "obstacle", OBSTACLE)])
    sigma = _plot("fused sigma of distance [m]", [
        ("/viz/fused.target_sigma_distance", "target", TARGET),
        ("/viz/fused.obstacle_sigma_distance", "obstacle", OBSTACLE)])
    agents = fl.TablePanel(title="agents", config=fl.TableConfig(topic_path="/viz/agents.agents"))

    def split(direction: str, *items: tuple[float, fl.Content]) -> fl.SplitContainer:
        return fl.SplitContainer(direction=direction,  # type: ignore[arg-type]
                                 items=[fl.SplitItem(proportion=p, content=c) for p, c in items])

    top = split("row", (3, camera), (3, scene),
                (2, split("column", (3, behaviour), (1, estop), (3, pose))))
    bottom = split("row", (3, split("column", (3, readings), (2, weights))),
                   (3, split("column", (1, distance), (1, sigma))), (2, agents))
    return fl.Layout(content=split("column", (3, top), (2, bottom)))


def layout_json() -> str:
    """The layout as the file holds it: the SDK's JSON, indented for review."""
    return json.dumps(json.loads(build_layout().to_json()), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    text = layout_json()
    if argv:
        with open(argv[0], "w") as handle:
            handle.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
