"""A Zenoh client driven over stdin/stdout, for tests that run it inside a network namespace.

The test process lives in the root namespace and cannot reach the addresses
of the namespaces it creates; it starts this script with ``ip netns exec`` and
sends one JSON request per line; each answer is one JSON line. Operations:

``open`` {settings, json5}: open a session with :class:`ZenohSettings` ``settings``
and raw ``json5`` inserts applied on top (to forge wrong credentials);
``request`` {key, args, timeout}; ``put`` {key, message: {schema fields}};
``collect`` {key}: start keeping samples of ``key``; ``collected`` {key}: count
and the newest decoded sample; ``status``; ``alive``;
``flood`` {key, message, rate_hz, duration}: put ``message`` repeatedly (in the background);
``quit``.
"""

from __future__ import annotations

import json
import sys
import threading
import time

from eha.client import alive_services, request, service_status
from eha.codec import decode_strict, encode
from eha.keys import Keys
from eha.messages import STREAMS, ActuatorCommand
from eha.zenoh_config import ZenohSettings, to_zenoh_config

MODELS = {m.SCHEMA: m for m in STREAMS.values()}


class Agent:
    def __init__(self) -> None:
        self.session = None
        self.keys: Keys | None = None
        self.samples: dict[str, list[bytes]] = {}
        self.subs: list = []
        self.floods: list[threading.Thread] = []

    def op_open(self, settings: dict, json5: dict | None = None) -> dict:
        import zenoh

        zs = ZenohSettings(**settings)
        conf = to_zenoh_config(zs)
        for path, value in (json5 or {}).items():
            conf.insert_json5(path, json.dumps(value))
        self.keys = Keys(zs.rig)
        try:
            self.session = zenoh.open(conf)
        except zenoh.ZError as exc:
            return {"opened": False, "error": str(exc).splitlines()[0]}
        return {"opened": True}

    def op_request(self, key: str, args: dict | None = None, timeout: float = 2.0) -> dict:
        try:
            return {"ack": request(self.session, key, args, timeout=timeout).model_dump(mode="json")}
        except (TimeoutError, RuntimeError) as exc:
            return {"ack": None, "error": str(exc)}

    def op_put(self, key: str, message: dict) -> dict:
        self.session.put(key, encode(MODELS[message["schema"]](**message)))
        return {}

    def op_collect(self, key: str) -> dict:
        store = self.samples.setdefault(key, [])
        self.subs.append(self.session.declare_subscriber(key, lambda s: store.append(s.payload.to_bytes())))
        return {}

    def op_collected(self, key: str) -> dict:
        store = self.samples.get(key, [])
        last = None
        if store:
            model = MODELS.get(_peek_schema(store[-1]))
            if model is not None:
                last = decode_strict(model, store[-1]).model_dump(mode="json", by_alias=True)
        return {"count": len(store), "last": last}

    def op_trace(self, key: str, since: int = 0) -> dict:
        """Control status samples from index ``since``: non-idle [reference, velocity] rows, and whether one is done."""
        from eha.messages import ControlStatus

        store = self.samples.get(key, [])
        rows, done, latched, note = [], False, False, ""
        for payload in store[since:]:
            msg = decode_strict(ControlStatus, payload)
            if msg.mode != "idle":
                rows.append([msg.reference, msg.velocity])
                latched = latched or msg.latched
            if msg.done and not done:
                done, note = True, msg.note
        return {"rows": rows, "done": done, "latched": latched, "note": note, "count": len(store)}

    def op_status(self) -> dict:
        return {"status": [s.model_dump(mode="json") for s in service_status(self.session, self.keys, timeout=1.0)]}

    def op_alive(self) -> dict:
        return {"alive": alive_services(self.session, self.keys, timeout=0.5)}

    def op_flood(self, key: str, message: dict, rate_hz: float, duration: float) -> dict:
        def run() -> None:
            pub = self.session.declare_publisher(key, express=True)
            end, seq = time.monotonic() + duration, 0
            while time.monotonic() < end:
                pub.put(encode(ActuatorCommand(**{**message, "seq": seq})))
                seq += 1
                time.sleep(1.0 / rate_hz)
            pub.undeclare()

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        self.floods.append(thread)
        return {}


def _peek_schema(payload: bytes) -> str:
    import msgpack

    return msgpack.unpackb(payload, raw=False).get("schema", "")


def main() -> int:
    agent = Agent()
    for line in sys.stdin:
        job = json.loads(line)
        op = job.pop("op")
        if op == "quit":
            break
        try:
            answer = getattr(agent, f"op_{op}")(**job)
        except Exception as exc:  # reported to the test, which fails with it
            answer = {"exception": f"{type(exc).__name__}: {exc}"}
        sys.stdout.write(json.dumps(answer) + "\n")
        sys.stdout.flush()
    for thread in agent.floods:
        thread.join(timeout=5.0)
    if agent.session is not None:
        agent.session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
