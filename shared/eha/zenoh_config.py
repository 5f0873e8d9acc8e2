"""Zenoh session configuration from validated settings.

The one-machine default is peer mode with explicit loopback endpoints and
multicast scouting off, so that it behaves the same on a laptop, a Raspberry Pi
and in a container. Each service listens on an ephemeral loopback port and
connects to the *hub* endpoint (``eha up`` opens the hub, a router-mode
session, in its own process; on a workstation any service can be the hub by
``mode = "router"``). Zenoh's gossip then connects the peers to each other
directly, so samples do not take the extra hop through the hub.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from .keys import DEFAULT_HUB, validate_segment


class ZenohSettings(BaseModel):
    """How a process joins the Zenoh network of a rig."""

    model_config = ConfigDict(extra="forbid")

    rig: str = Field(default="sim", description="rig name, the second chunk of every key")
    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] = Field(default_factory=lambda: [DEFAULT_HUB])
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    multicast_scouting: bool = False
    config_file: Path | None = Field(
        default=None, description="a zenoh JSON5 config file applied before the fields above"
    )

    @field_validator("rig")
    @classmethod
    def _rig_is_a_chunk(cls, value: str) -> str:
        return validate_segment(value, "rig name")

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints_have_protocol(cls, value: list[str]) -> list[str]:
        for endpoint in value:
            proto, sep, address = endpoint.partition("/")
            if not sep or not address or proto not in {"tcp", "udp", "tls", "quic", "unixsock-stream", "ws"}:
                raise ValueError(f"endpoint {endpoint!r} must look like tcp/127.0.0.1:7447")
        return value


def to_zenoh_config(settings: ZenohSettings):
    """Build a :class:`zenoh.Config` (imported here so that numerics never import zenoh)."""
    import zenoh

    conf = zenoh.Config.from_file(str(settings.config_file)) if settings.config_file else zenoh.Config()
    # Config values are JSON5 text: every value goes through json.dumps.
    conf.insert_json5("mode", json.dumps(settings.mode))
    conf.insert_json5("connect/endpoints", json.dumps(settings.connect))
    conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    return conf


def hub_settings(base: ZenohSettings, endpoint: str = DEFAULT_HUB) -> ZenohSettings:
    """Settings for the hub session of ``eha up``: router mode, listening on ``endpoint``."""
    return base.model_copy(update={"mode": "router", "listen": [endpoint], "connect": []})
