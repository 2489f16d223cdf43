"""config/foxglove_layout.json: valid JSON, every panel placed, every topic it reads one of the contract's."""
import json
import re

from delta_twin.core import contract
from delta_twin.io.config import config_dir
from delta_twin.twin.monitor import COLUMNS

KNOWN = set(contract.TOPIC_TYPES) | {contract.MEASURED_PREFIX + t for t in contract.TOPIC_TYPES}


def _leaves(node):
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def test_layout_panels_and_topics():
    doc = json.loads((config_dir() / "foxglove_layout.json").read_text())
    panels = doc["configById"]
    assert sorted(_leaves(doc["layout"])) == sorted(panels)            # every panel placed, once
    assert {p.split("!")[0] for p in panels} >= {"3D", "Plot", "DiagnosticSummary"}
    three_d = panels["3D!robot"]
    assert three_d["followTf"] == contract.FRAME
    assert set(three_d["topics"]) == {contract.ROBOT_MARKERS, contract.MEASURED_PREFIX + contract.ROBOT_MARKERS}
    topics = set(three_d["topics"]) | {panels["DiagnosticSummary!diagnostics"]["topicToRender"]}
    for name, cfg in panels.items():
        for path in cfg.get("paths", []):
            topic = re.match(r"(/[^.]+)\.", path["value"]).group(1)
            topics.add(topic)
            if topic == contract.DEVIATION:              # data[0] is t, then COLUMNS in order
                k = int(re.search(r"data\[(\d+)\]", path["value"]).group(1))
                assert path["label"] == "e_" + COLUMNS[k - 1], (name, path)
    topics.add(panels["RawMessages!diagnosis"]["topicPath"].split(".")[0])
    assert topics <= KNOWN, topics - KNOWN
    assert contract.DIAGNOSIS in topics and contract.JOINT_STATES in topics
