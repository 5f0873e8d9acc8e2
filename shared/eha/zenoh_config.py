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
import os
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .keys import DEFAULT_HUB, validate_segment

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")

#: Zenoh's runtime threads (the ``ZENOH_RUNTIME`` environment variable, read when a process
#: first needs them): one RX worker instead of Zenoh's two. With two, the work-stealing
#: scheduler woke both for each message received; at 1 kHz that is 1000 more wake-ups a
#: second in every process that receives a per-sample stream, and a wake-up costs 50-140 us of
#: CPU on a 2-core VM (docs/architecture.md, "Wake-ups"). A ``ZENOH_RUNTIME`` set by the user
#: is left as it is.
ZENOH_RUNTIME = "(rx: (worker_threads: 1))"


class SecuritySettings(BaseModel):
    """TLS, credentials and access control of a secure deployment (docs/security.md).

    ``directory`` (written by ``eha secure init``) with ``host`` and ``user``
    fills in every file; each file can also be given on its own.
    """

    model_config = ConfigDict(extra="forbid")

    enabled: bool = False
    directory: Path | None = Field(default=None, description="directory written by `eha secure init`")
    host: str | None = Field(default=None, description="this machine's name in the directory (its certificate)")
    user: str | None = Field(default=None, description="role this process authenticates as (usrpwd user)")
    ca: Path | None = Field(default=None, description="CA certificate that signs every host [PEM]")
    cert: Path | None = Field(default=None, description="this host's certificate [PEM]")
    key: Path | None = Field(default=None, description="this host's private key [PEM, mode 600]")
    password_file: Path | None = Field(default=None, description="file holding the user's password [mode 600]")
    dictionary_file: Path | None = Field(default=None, description="hub only: every user:password [mode 600]")

    @model_validator(mode="after")
    def _complete(self) -> "SecuritySettings":
        from . import security

        d = self.directory
        if d is not None:
            self.ca = self.ca or d / security.CA_CERT
            if self.host:
                self.cert = self.cert or security.host_cert(d, self.host)
                self.key = self.key or security.host_key(d, self.host)
            if self.user:
                self.password_file = self.password_file or security.password_file(d, self.user)
            if self.dictionary_file is None and (d / security.DICTIONARY).exists():
                self.dictionary_file = d / security.DICTIONARY
        if self.enabled:
            missing = [n for n in ("ca", "cert", "key") if getattr(self, n) is None]
            if missing:
                raise ValueError(f"security is on but {', '.join(missing)} is not set "
                                 "(set directory + host, or each file)")
            if self.user is not None and self.user not in security.ROLES:
                raise ValueError(f"user {self.user!r} is no role; roles: {', '.join(security.ROLES)}")
        return self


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
    security: SecuritySettings = Field(default_factory=SecuritySettings)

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

    @model_validator(mode="after")
    def _secure_endpoints(self) -> "ZenohSettings":
        if not self.security.enabled:
            return self
        for endpoint in (*self.connect, *self.listen):
            proto, _, address = endpoint.partition("/")
            host = address.rsplit(":", 1)[0]
            if proto != "tls" and host not in LOOPBACK_HOSTS:
                raise ValueError(f"security is on: {endpoint!r} would be clear text beyond this machine; "
                                 "use tls/ (plain tcp/ only on loopback)")
        if self.mode == "peer":
            # Peers connect to each other directly, around the hub and its access control.
            raise ValueError("security is on: mode must be 'client' (services) or 'router' (the hub), not 'peer'")
        if self.multicast_scouting:
            raise ValueError("security is on: multicast scouting must be off")
        return self


def _insert_security(conf, sec: SecuritySettings, mode: str, rig: str) -> None:
    from . import security

    tls = {"root_ca_certificate": str(sec.ca), "enable_mtls": True, "verify_name_on_connect": True,
           "connect_certificate": str(sec.cert), "connect_private_key": str(sec.key),
           "listen_certificate": str(sec.cert), "listen_private_key": str(sec.key)}
    for name, value in tls.items():
        conf.insert_json5(f"transport/link/tls/{name}", json.dumps(value))
    if mode == "router":
        if sec.dictionary_file is None:
            raise security.InsecureConfig("the hub needs the usrpwd dictionary_file")
        security.read_secret(sec.dictionary_file)  # refuses a world-readable dictionary
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(sec.dictionary_file)))
        block = security.access_control(rig)
        conf.insert_json5("access_control", json.dumps(block))
        # Check what Zenoh parsed, not what was meant: a dropped list disables ACL silently.
        security.verify_access_control(json.loads(conf.get_json("access_control")))
    else:
        if sec.user is None or sec.password_file is None:
            raise security.InsecureConfig("a secure session needs user and password_file")
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(sec.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(security.read_secret(sec.password_file)))


def to_zenoh_config(settings: ZenohSettings):
    """Build a :class:`zenoh.Config` (imported here so that numerics never import zenoh).

    Also sets :data:`ZENOH_RUNTIME` for this process (and the services it starts), unless set.
    """
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    import zenoh

    conf = zenoh.Config.from_file(str(settings.config_file)) if settings.config_file else zenoh.Config()
    # Config values are JSON5 text: every value goes through json.dumps.
    conf.insert_json5("mode", json.dumps(settings.mode))
    conf.insert_json5("connect/endpoints", json.dumps(settings.connect))
    conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    if settings.security.enabled:
        # model_copy() skips validation: check endpoints and mode again before going secure.
        ZenohSettings.model_validate(settings.model_dump())
        _insert_security(conf, settings.security, settings.mode, settings.rig)
    return conf


def hub_settings(base: ZenohSettings, endpoint: str = DEFAULT_HUB) -> ZenohSettings:
    """Settings for the hub session of ``eha up``: router mode, listening on ``endpoint``."""
    return base.model_copy(update={"mode": "router", "listen": [endpoint], "connect": []})
