"""deploy/foxglove-layout.json plots fields that exist, on topics the bridge and MCAP recordings have."""

from __future__ import annotations

import json
import typing
from pathlib import Path

from eha.keys import Keys
from eha.messages import STREAMS
from eha.recording import _strip
from eha.recording_mcap import topic

LAYOUT = Path(__file__).resolve().parents[1] / "deploy" / "foxglove-layout.json"


def fields(model) -> set[str]:
    """Message paths of a model's JSON: scalar fields, dict fields as name.<anything>."""
    out = set()
    for name, info in model.model_fields.items():
        shown = info.alias or name
        base, _ = _strip(info.annotation)
        out.add(f"{shown}.*" if typing.get_origin(base) is dict else shown)
    return out


def test_layout_paths_name_real_topics_and_fields():
    layout = json.loads(LAYOUT.read_text())
    keys = Keys("sim")
    by_topic = {topic(getattr(keys, n)): STREAMS[n] for n in STREAMS}
    bridge_only = {"/eha/sim/status", "/eha/sim/alive"}
    paths = [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])]
    assert len(paths) >= 8
    for path in paths:
        name, _, field = path.partition(".")
        assert name in by_topic, path
        known = fields(by_topic[name])
        assert field in known or f"{field.split('.')[0]}.*" in known, path
    raw = [cfg["topicPath"] for cfg in layout["configById"].values() if "topicPath" in cfg]
    assert set(raw) == bridge_only
    # Every panel of the configuration is placed in the layout tree, and nothing else is.
    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])
    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])
