import json
from pathlib import Path

from gcs.recording.foxglove import FORMATION_FRAME, vehicle_topic
from gcs.recording.recorder import COORDINATOR_TOPIC, LOG_TOPIC, SCENE_TOPIC, tracking_error_topic
from gcs.recording.schemas import ATTITUDE_ERROR_SCHEMA, COORDINATOR_STATE_SCHEMA, POSITION_ERROR_SCHEMA

LAYOUT = Path(__file__).resolve().parents[3] / "foxglove" / "formation-layout.json"


def _leaves(node):
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def test_layout_panels_exist_and_3d_shows_the_scene_following_the_formation():
    layout = json.loads(LAYOUT.read_text())
    config = layout["configById"]
    leaves = _leaves(layout["layout"])
    tabbed = [t["layout"] for t in config["Tab!errors"]["tabs"]]
    assert set(leaves + tabbed) == set(config)
    three_d = config["3D!formation"]
    assert three_d["topics"][SCENE_TOPIC]["visible"] is True
    assert three_d["followTf"] == FORMATION_FRAME
    assert config["RosOut!log"]["topicToRender"] == LOG_TOPIC
    assert vehicle_topic(1, "location") in config["Map!map"]["topicColors"]


def test_plot_paths_name_recorded_topics_and_fields():
    config = json.loads(LAYOUT.read_text())["configById"]
    fields = {COORDINATOR_TOPIC: set(COORDINATOR_STATE_SCHEMA["properties"])}
    for i in range(1, 6):
        fields[tracking_error_topic(i, "position")] = set(POSITION_ERROR_SCHEMA["properties"])
        fields[tracking_error_topic(i, "attitude")] = set(ATTITUDE_ERROR_SCHEMA["properties"])
    n = 0
    for pid, panel in config.items():
        if pid.startswith("Plot!"):
            for path in panel["paths"]:
                topic, field = path["value"].rsplit(".", 1)
                assert field in fields[topic], path["value"]
                n += 1
    assert n == 6 * 5 + 2
