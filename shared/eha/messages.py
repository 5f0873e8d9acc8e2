"""The message contract: one pydantic model per message, msgpack on the wire.

Every message carries ``schema`` (its type name) and ``version`` (the schema
version of that type); every sample additionally carries ``source`` (the
publishing service instance), ``seq`` (the sample index at that source) and
``t`` (the sample time in seconds on the source's clock — simulation time for
the simulator, monotonic time since start for the I/O bridge).

Units are SI throughout: pascal, metre, metre per second, volt, second. The
field tables in ``docs/contract.md`` are generated from these models by
``tools/contract_table.py``.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field

SCHEMA_VERSION = 2


#: Checked in pydantic-core (a Python validator here cost the denoiser 12 calls per sample).
Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNegInt = Annotated[int, Field(ge=0)]


class Message(BaseModel):
    """Base of every message: strict, immutable, versioned."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)

    SCHEMA: ClassVar[str] = "message"
    schema_: str = Field(alias="schema", default="", description="message type name (filled in)")
    version: int = Field(default=SCHEMA_VERSION, description="schema version of that type")

    def model_post_init(self, __context: Any) -> None:
        if self.schema_ == "":
            object.__setattr__(self, "schema_", self.SCHEMA)
        elif self.schema_ != self.SCHEMA:
            raise ValueError(f"schema {self.schema_!r} is not {self.SCHEMA!r}")
        if self.version != SCHEMA_VERSION:
            raise ValueError(f"schema version {self.version} is not supported (expected {SCHEMA_VERSION})")


class Sample(Message):
    """A time-stamped sample of a stream."""

    source: Annotated[str, Field(min_length=1, max_length=64)] = Field(description="publishing instance")
    seq: NonNegInt = Field(description="sample index at the source")
    t: Finite = Field(description="sample time on the source's clock [s]")


class SensorSample(Sample):
    """Pressures and rod position as measured (I/O bridge) or simulated (simulator), with the
    actuator output applied in the step that ended at this sample and the guard state after it.

    Sample ``k`` carries what the actuator side applied after publishing sample ``k - 1``
    and before taking sample ``k`` (simulator: over ``[t_(k-1), t_k)``; I/O bridge:
    written at the deadline after sample ``k - 1``), after hold, clamp and trip. The
    command applied over sample ``k``'s own period is therefore in sample ``k + 1``.
    The defaults are the safe state of a disarmed guard (a publisher that drives nothing).
    """

    SCHEMA: ClassVar[str] = "sensor.sample"
    p_a: Finite = Field(description="cap-side pressure [Pa]")
    p_b: Finite = Field(description="rod-side pressure [Pa]")
    x: Finite = Field(description="rod position from the encoder [m]")
    adc_a: int | None = Field(default=None, description="raw ADC code, channel A")
    adc_b: int | None = Field(default=None, description="raw ADC code, channel B")
    encoder: int | None = Field(default=None, description="raw encoder count")
    dt: Annotated[float, Field(gt=0)] = Field(description="nominal sample period [s]")
    applied_u: Finite = Field(default=0.0, description="motor voltage applied in the step before this "
                              "sample, after the guard's clamp, hold and trip [V]")
    applied_sol_y: bool = Field(default=False, description="solenoid Y as applied in that step")
    applied_sol_z: bool = Field(default=False, description="solenoid Z as applied in that step")
    applied_reply_to: NonNegInt | None = Field(
        default=None, description="reply_to of the command applied in that step (None: the safe state, or "
        "a command without reply_to); below seq - 1: an older command was held")
    armed: bool = Field(default=False, description="guard armed after that step")
    tripped: bool = Field(default=False, description="guard tripped (latched safe state) after that step")


#: Most rows a :class:`SensorBlock` may carry (100 ms at 1 kHz; its payload stays far below the sample limit).
MAX_BLOCK_ROWS = 100


class SensorBlock(Sample):
    """Consecutive :class:`SensorSample` s of one source as columns, for the consumers that need every sample.

    Row ``i`` is sample ``seq + i``; ``seq`` and ``t`` are those of the first row. The
    actuator side publishes every sample on ``sensor/raw`` (for the loop) and, every
    ``block_rows`` samples, the same samples again as one block on ``sensor/block``, so
    that the denoiser and the fault detector wake up and decode once per block instead
    of once per sample (``docs/architecture.md``, "Cost of the observers"). A block ends
    early where the source's ``seq`` is not consecutive, and when the source stops.
    """

    SCHEMA: ClassVar[str] = "sensor.block"
    dt: Annotated[float, Field(gt=0)] = Field(description="nominal sample period [s]")
    times: list[Finite] = Field(description="sample time of each row [s]; times[0] == t")
    p_a: list[Finite] = Field(description="cap-side pressure of each row [Pa]")
    p_b: list[Finite] = Field(description="rod-side pressure of each row [Pa]")
    x: list[Finite] = Field(description="rod position of each row [m]")
    adc_a: list[int | None] = Field(description="raw ADC code, channel A, of each row")
    adc_b: list[int | None] = Field(description="raw ADC code, channel B, of each row")
    encoder: list[int | None] = Field(description="raw encoder count of each row")
    applied_u: list[Finite] = Field(description="SensorSample.applied_u of each row [V]")
    applied_sol_y: list[bool] = Field(description="SensorSample.applied_sol_y of each row")
    applied_sol_z: list[bool] = Field(description="SensorSample.applied_sol_z of each row")
    applied_reply_to: list[NonNegInt | None] = Field(description="SensorSample.applied_reply_to of each row")
    armed: list[bool] = Field(description="SensorSample.armed of each row")
    tripped: list[bool] = Field(description="SensorSample.tripped of each row")

    #: The columns, each one value per row (in the order of :class:`SensorSample`'s fields).
    COLUMNS: ClassVar[tuple[str, ...]] = ("times", "p_a", "p_b", "x", "adc_a", "adc_b", "encoder", "applied_u",
                                          "applied_sol_y", "applied_sol_z", "applied_reply_to", "armed", "tripped")

    def model_post_init(self, __context: Any) -> None:
        super().model_post_init(__context)
        n = len(self.times)
        if not 1 <= n <= MAX_BLOCK_ROWS:
            raise ValueError(f"a block has 1 to {MAX_BLOCK_ROWS} rows, not {n}")
        short = [c for c in self.COLUMNS if len(getattr(self, c)) != n]
        if short:
            raise ValueError(f"columns {', '.join(short)} do not have the {n} rows of times")
        if self.times[0] != self.t:
            raise ValueError(f"times[0] {self.times[0]!r} is not t {self.t!r}")

    def __len__(self) -> int:
        return len(self.times)


class DenoisedSample(Sample):
    """Denoised pressures; ``seq`` and ``t`` are those of the raw sample they correspond to."""

    SCHEMA: ClassVar[str] = "sensor.denoised"
    p_a: Finite
    p_b: Finite
    x: Finite
    velocity: Finite = Field(description="rod velocity estimate [m/s]")
    acceleration: Finite = Field(description="rod acceleration estimate [m/s^2]")
    jerk: Finite = Field(description="rod jerk estimate [m/s^3]")
    delay: NonNegInt = Field(description="samples between this output and the newest input")


class ActuatorCommand(Sample):
    """Motor voltage and solenoid states for the actuator side (bridge or simulator)."""

    SCHEMA: ClassVar[str] = "actuator.command"
    u: Finite = Field(description="motor command [V], bounded by the actuator's limit")
    sol_y: bool = False
    sol_z: bool = False
    reply_to: NonNegInt | None = Field(default=None, description="seq of the sensor sample this answers")
    nonce: Annotated[str, Field(max_length=64)] | None = Field(
        default=None, description="the arm nonce of the controller instance that armed the guard")


class ActuatorState(Sample):
    """What the actuator side applied, and whether its command guard is armed or tripped."""

    SCHEMA: ClassVar[str] = "actuator.state"
    u: Finite
    sol_y: bool
    sol_z: bool
    armed: bool
    tripped: bool
    reason: str = ""
    last_trip: str = Field(default="", description="reason of the guard's most recent trip, kept as history "
                           "after the disarm that acknowledges it (empty: no trip since start)")
    late_commands: NonNegInt | None = Field(
        default=None, description="commands this actuator counted late since it started (its status counter "
        "`late_commands`), so that a recording holds it; None: not counted by the publisher")


class ControlStatus(Sample):
    """Controller status at the loop rate."""

    SCHEMA: ClassVar[str] = "control.status"
    mode: str
    profile: str = ""
    reference: Finite
    velocity: Finite
    error: Finite
    u_h: Finite = 0.0
    u_f: Finite = 0.0
    weights: tuple[Finite, Finite] = Field(default=(1.0, 0.0), description="weights of U_H and U_F (eq 62)")
    u: Finite
    sol_y: bool
    sol_z: bool
    p_a: Finite
    p_b: Finite
    x: Finite
    dof_set: Finite = 0.0
    latched: bool = False
    done: bool = False
    note: str = Field(default="", description="why a run ended early, e.g. the actuator guard tripped")


class JoystickSample(Sample):
    """The operator's joystick axis (the thesis's human signal controller), normalised."""

    SCHEMA: ClassVar[str] = "operator.joystick"
    value: Annotated[float, Field(ge=-1.0, le=1.0)] = Field(description="axis position, -1 .. 1")


class FaultStatus(Sample):
    """Degree of Fault and its components at every detector update."""

    SCHEMA: ClassVar[str] = "fault.dof"
    dof: Finite
    dof_sigma: Finite
    dof_l: Finite
    dof_4: Finite
    indicators: dict[str, float] = Field(default_factory=dict)
    detected: bool
    fault_type: Literal["none", "internal_leakage", "bulk_modulus", "unknown"] = "none"
    confidence: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    window_t0: Finite
    window_t1: Finite
    dormant: bool = False
    method: Literal["fractal", "flow_balance"] = Field(
        default="fractal", description="detector that produced the status: fractal/wavelet DoF or flow balance")
    decidable: bool = Field(
        default=True, description="False when the detector cannot decide at t (no silent blindness); see reason")
    reason: str = Field(default="", description="why the detector cannot decide (empty when decidable)")
    decidable_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = Field(
        default=1.0, description="share of this detector's decisions since its start that were decidable")


class PlantTruth(Sample):
    """True plant state from the simulator (for validation; a rig has no such key)."""

    SCHEMA: ClassVar[str] = "sim.truth"
    x: Finite
    v: Finite
    p_a: Finite
    p_b: Finite
    omega: Finite
    leakage_coeff: Finite
    leakage_flow: Finite
    bulk_modulus: Finite
    load_mass: Finite


class Request(Message):
    """A command sent as a Zenoh query payload; ``args`` depend on the verb."""

    SCHEMA: ClassVar[str] = "request"
    origin: str = "cli"
    args: dict[str, Any] = Field(default_factory=dict)


class Ack(Message):
    """The reply to a :class:`Request`."""

    SCHEMA: ClassVar[str] = "ack"
    ok: bool
    service: str
    message: str = ""
    state: dict[str, Any] = Field(default_factory=dict)


class ServiceStatus(Message):
    """Reply to a status query: identity, uptime, counters and effective configuration."""

    SCHEMA: ClassVar[str] = "service.status"
    service: str
    instance: str
    package_version: str
    uptime_s: Finite
    counters: dict[str, int] = Field(default_factory=dict)
    config: dict[str, Any] = Field(default_factory=dict)


#: Streams that carry another stream's samples again in another form (not recorded: the recorder
#: keeps the original), by the attribute of :class:`eha.keys.Keys` they are published on.
DERIVED_STREAMS: dict[str, type[Sample]] = {"sensor_block": SensorBlock}

#: Stream messages by the attribute of :class:`eha.keys.Keys` they are published on.
STREAMS: dict[str, type[Sample]] = {
    "sensor_raw": SensorSample,
    "sensor_denoised": DenoisedSample,
    "actuator_command": ActuatorCommand,
    "actuator_state": ActuatorState,
    "control_status": ControlStatus,
    "joystick": JoystickSample,
    "fault_dof": FaultStatus,
    "sim_truth": PlantTruth,
}
