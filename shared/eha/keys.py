"""Every Zenoh key expression of eha-ftc, in one place.

Keys have the form ``eha/<rig>/<domain>/<signal>``. The table below is the
contract for external tools; ``docs/contract.md`` renders the same table with
publishers, rates and fields. Build keys through :class:`Keys` rather than by
string formatting so that a rename happens here only.

==========================================  =====================  ==============
key                                         publisher              message
==========================================  =====================  ==============
eha/<rig>/sensor/raw                        io-bridge | simulator  SensorSample
eha/<rig>/sensor/block                      io-bridge | simulator  SensorBlock
eha/<rig>/sensor/denoised                   denoiser               DenoisedSample
eha/<rig>/actuator/command                  controller             ActuatorCommand
eha/<rig>/actuator/state                    io-bridge | simulator  ActuatorState
eha/<rig>/control/status                    controller             ControlStatus
eha/<rig>/operator/joystick                 joystick | virtual     JoystickSample
eha/<rig>/fault/dof                         fault-detector         FaultStatus
eha/<rig>/sim/truth                         simulator              PlantTruth
eha/<rig>/<domain>/cmd/<verb>   (query)     the domain's service   Request -> Ack
eha/<rig>/status/<service>      (query)     every service          ServiceStatus
eha/<rig>/alive/<service>       (liveliness) every service         -
eha/<rig>/claim/<service>/<stamp> (liveliness) every service       -
==========================================  =====================  ==============
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property

_SEGMENT = re.compile(r"^[A-Za-z0-9_\-]+$")

#: The hub endpoint of one machine (``eha up``); here, not in zenoh_config, so the CLI starts without pydantic.
DEFAULT_HUB = "tcp/127.0.0.1:7447"

#: Publisher QoS of each stream, by key suffix below ``eha/<rig>/``: (Zenoh priority, congestion
#: control). Zenoh keeps one transmission queue per priority on every hop (publisher, hub,
#: subscriber's link), so telemetry that fills its queue on a busy machine delays and drops
#: only telemetry.
#:
#: * ``REAL_TIME``: the loop's own two messages. A sample or a command lost in lock-step timing
#:   stalls the loop until the guard trips (twice in one loaded run of the two-host test,
#:   "no command for sample 4418 within 30 s"), and in paced timing it is a late command.
#: * ``BLOCK``: streams whose every sample the consumers need; their publishers wait on a full
#:   queue instead of dropping. ``sensor/raw``: a gap restarts the denoiser's and the fault
#:   detector's windows. ``fault/dof``: every status is a decision; a detector that catches up on
#:   a backlog (or is fed a replay) publishes a burst of them, and with DROP a busy machine lost
#:   some of the burst. ``sensor/block``: ``sensor/raw`` again, in blocks, for those consumers.
#:   ``sensor/denoised``: the same windows downstream of the denoiser (a loaded
#:   machine lost 36 of 632 rows on the way to one subscriber). ``actuator/command``: in its own
#:   queue only commands can fill it, and the actuator side's watchdog, not the transport, decides
#:   what a late one means.
#: * ``DROP``: telemetry, where the newest sample matters and an old one is worth nothing.
STREAM_QOS = {
    "sensor/raw": ("REAL_TIME", "BLOCK"),
    "actuator/command": ("REAL_TIME", "BLOCK"),
    "operator/joystick": ("INTERACTIVE_HIGH", "DROP"),
    "sensor/block": ("DATA_HIGH", "BLOCK"),
    "sensor/denoised": ("DATA_HIGH", "BLOCK"),
    "fault/dof": ("DATA_HIGH", "BLOCK"),
    "actuator/state": ("DATA", "DROP"),
    "control/status": ("DATA", "DROP"),
    "sim/truth": ("DATA_LOW", "DROP"),
}
#: The streams published with congestion control BLOCK (see :data:`STREAM_QOS`).
LOSSLESS_STREAMS = tuple(suffix for suffix, (_, congestion) in STREAM_QOS.items() if congestion == "BLOCK")

#: The services that may run; their names appear in liveliness and status keys.
SERVICES = ("simulator", "io-bridge", "controller", "denoiser", "fault-detector", "tuner", "recorder", "foxglove",
            "dashboard")


def validate_segment(value: str, what: str = "segment") -> str:
    """Return ``value`` if it is a single key-expression chunk, else raise ``ValueError``."""
    if not _SEGMENT.match(value):
        raise ValueError(f"{what} {value!r} must match [A-Za-z0-9_-]+ (no '/', '*', '$' or spaces)")
    return value


@dataclass(frozen=True)
class Keys:
    """Key expressions for one rig."""

    rig: str = "sim"

    def __post_init__(self) -> None:
        validate_segment(self.rig, "rig name")

    def _k(self, *parts: str) -> str:
        return "/".join(("eha", self.rig, *parts))

    # -- data streams -------------------------------------------------------
    @cached_property
    def sensor_raw(self) -> str:
        return self._k("sensor", "raw")

    @cached_property
    def sensor_block(self) -> str:
        return self._k("sensor", "block")

    @cached_property
    def sensor_denoised(self) -> str:
        return self._k("sensor", "denoised")

    @cached_property
    def actuator_command(self) -> str:
        return self._k("actuator", "command")

    @cached_property
    def actuator_state(self) -> str:
        return self._k("actuator", "state")

    @cached_property
    def control_status(self) -> str:
        return self._k("control", "status")

    @cached_property
    def joystick(self) -> str:
        return self._k("operator", "joystick")

    @cached_property
    def fault_dof(self) -> str:
        return self._k("fault", "dof")

    @cached_property
    def sim_truth(self) -> str:
        return self._k("sim", "truth")

    # -- request/acknowledge (queryables) -------------------------------------
    def command(self, domain: str, verb: str) -> str:
        return self._k(validate_segment(domain, "domain"), "cmd", validate_segment(verb, "verb"))

    # -- service management -----------------------------------------------------
    def status(self, service: str) -> str:
        return self._k("status", validate_segment(service, "service"))

    def alive(self, service: str) -> str:
        return self._k("alive", validate_segment(service, "service"))

    def claim(self, service: str, stamp: str = "*") -> str:
        """A starting service's claim on its name; ``stamp`` orders rival claims (``*``: all of them)."""
        return self._k("claim", validate_segment(service, "service"), stamp if stamp == "*" else
                       validate_segment(stamp, "claim stamp"))

    def stream(self, suffix: str) -> str:
        """The key of a stream given by its suffix below ``eha/<rig>/`` (``"sensor/raw"``)."""
        return self._k(*(validate_segment(part) for part in suffix.split("/")))

    @cached_property
    def alive_all(self) -> str:
        return self._k("alive", "*")

    @cached_property
    def status_all(self) -> str:
        return self._k("status", "*")

    def service_of_alive_key(self, key: str) -> str:
        """Service name from a liveliness key ``eha/<rig>/alive/<service>``."""
        prefix = self._k("alive") + "/"
        if not key.startswith(prefix):
            raise ValueError(f"{key!r} is not a liveliness key of rig {self.rig!r}")
        return key[len(prefix):]


#: Command verbs by domain: (domain, verb) pairs answered by queryables.
COMMANDS = {
    "sim": ("fault", "load", "reset"),
    "actuator": ("arm", "disarm"),
    "control": ("run", "stop", "mode", "profile", "gains", "maintenance"),
    "denoiser": ("config",),
    "fault": ("activate", "dormant"),
    "recorder": ("start", "stop"),
    "tuner": ("start", "stop", "status"),
}
