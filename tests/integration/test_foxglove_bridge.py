"""The Foxglove bridge seen by a plain Foxglove-protocol WebSocket client (not the SDK's own objects)."""

from __future__ import annotations

import asyncio
import json
import struct
import time

import pytest

from eha.codec import encode
from eha.messages import STREAMS, FaultStatus, SensorSample, ServiceStatus
from eha.recording_mcap import json_schema, topic

from .conftest import free_port

pytestmark = pytest.mark.integration
websockets = pytest.importorskip("websockets")

# foxglove-sdk >= 0.2x speaks foxglove.sdk.v1 (the renamed foxglove.websocket.v1: the same messages)
# and answers foxglove.websocket.v1 with HTTP 400.
PROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


class Client:
    """The client side of the Foxglove WebSocket protocol: advertise -> subscribe -> message data."""

    def __init__(self, ws) -> None:
        self.ws = ws
        self.channels: dict[str, dict] = {}
        self.subscriptions: dict[int, str] = {}
        self.received: dict[str, list[dict]] = {}

    async def pump(self, until, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not until():
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"received {({k: len(v) for k, v in self.received.items()})}")
            try:
                frame = await asyncio.wait_for(self.ws.recv(), min(left, 0.2))
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    self.channels.update({c["topic"]: c for c in op["channels"]})
            elif frame[0] == MESSAGE_DATA:
                sub, _log_time = struct.unpack_from("<IQ", frame, 1)
                self.received.setdefault(self.subscriptions[sub], []).append(json.loads(frame[13:]))

    async def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sub = len(self.subscriptions) + 1
            self.subscriptions[sub] = topic
            subs.append({"id": sub, "channelId": self.channels[topic]["id"]})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))


def test_channels_schemas_messages_status_and_liveliness(rig):
    port = free_port()
    rig.start("foxglove", f"port={port}", 'every={"sensor_raw": 2}', "status_period_s=0.5")
    keys = rig.keys
    status_topic, alive_topic = f"/eha/{keys.rig}/status", f"/eha/{keys.rig}/alive"
    raw_topic, dof_topic = topic(keys.sensor_raw), topic(keys.fault_dof)
    sent: dict[int, SensorSample] = {}
    dofs = [FaultStatus(source="fd", seq=k, t=k * 0.5, dof=0.1 * k, dof_sigma=0.0, dof_l=0.0, dof_4=0.0,
                        indicators={"leak_lpm": 1.5 * k}, detected=k > 2, window_t0=0.0, window_t1=k * 0.5,
                        method="flow_balance") for k in range(1, 5)]

    async def session() -> Client:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[PROTOCOL]) as ws:
            assert ws.subprotocol == PROTOCOL
            client = Client(ws)
            wanted = {topic(getattr(keys, n)) for n in STREAMS} | {status_topic, alive_topic}
            await client.pump(lambda: wanted <= set(client.channels), 20.0)
            await client.subscribe(raw_topic, dof_topic, status_topic, alive_topic)
            # The bridge forwards only what arrives after the subscription: publish until it flows.
            k = 0
            while len(client.received.get(raw_topic, [])) < 10:
                for _ in range(10):
                    sent[k] = SensorSample(source="sim", seq=k, t=k * 1e-3, p_a=5e5 + k, p_b=6e5 - k / 3,
                                           x=0.1 + k * 1e-7, adc_a=k, dt=1e-3)
                    rig.session.put(keys.sensor_raw, encode(sent[k]))
                    k += 1
                try:
                    await client.pump(lambda: len(client.received.get(raw_topic, [])) >= 10, 0.1)
                except TimeoutError:
                    assert k < 20000, "the bridge forwarded nothing"
            for m in dofs:
                rig.session.put(keys.fault_dof, encode(m))
            token = rig.session.liveliness().declare_token(keys.alive("probe"))
            await client.pump(lambda: any(a == {"service": "probe", "alive": True}
                                          for a in client.received.get(alive_topic, [])), 10.0)
            token.undeclare()
            await client.pump(lambda: len(client.received.get(dof_topic, [])) >= len(dofs)
                              and any(s["instance"] == "foxglove" for s in client.received.get(status_topic, []))
                              and {"service": "probe", "alive": False} in client.received.get(alive_topic, []),
                              10.0)
            return client

    client = asyncio.run(session())
    # Every stream is a JSON channel with its model's JSON Schema; status and liveliness too.
    for name, model in STREAMS.items():
        ch = client.channels[topic(getattr(keys, name))]
        assert (ch["encoding"], ch["schemaEncoding"], ch["schemaName"]) == ("json", "jsonschema", model.SCHEMA)
        assert json.loads(ch["schema"]) == json_schema(model)
    assert json.loads(client.channels[status_topic]["schema"]) == json_schema(ServiceStatus)
    # Received fields equal the bus messages; downsampled to the even seq (every sensor_raw = 2).
    raw = client.received[raw_topic]
    assert raw and all(m["seq"] % 2 == 0 for m in raw)
    assert all(m == sent[m["seq"]].model_dump(by_alias=True, mode="json") for m in raw)
    seqs = [m["seq"] for m in raw]
    assert seqs == sorted(seqs) and all(b - a == 2 for a, b in zip(seqs, seqs[1:]))  # nothing lost after the first
    assert client.received[dof_topic] == [m.model_dump(by_alias=True, mode="json") for m in dofs]
    assert {"service": "foxglove", "alive": True} in client.received[alive_topic]
    st = next(s for s in client.received[status_topic] if s["instance"] == "foxglove")
    assert ServiceStatus.model_validate(st).config["port"] == port
