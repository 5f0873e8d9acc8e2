"""``sensor/block``: the actuator side's samples again, in blocks, and their rows for the consumers.

The loop needs every sample at once, one message each (``sensor/raw``); the
observers (denoiser, fault detector) need every sample but not at once. One
Zenoh message costs a subscriber about as much as its whole processing of a
sample (``docs/architecture.md``, "Cost of the observers"), so the actuator side
also publishes its samples as :class:`~eha.messages.SensorBlock` s of
``block_rows`` consecutive rows, and the observers subscribe to those.

:class:`BlockBuilder` collects the samples a process built (no validation again:
they were validated when built); :func:`block_rows` turns a received block back
into rows that have the attributes of a :class:`~eha.messages.SensorSample`,
so a consumer handles a sample and a block's rows with the same code.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

from pydantic import BaseModel, Field

from .codec import Decoder
from .keys import Keys
from .messages import MAX_BLOCK_ROWS, SCHEMA_VERSION, SensorBlock, SensorSample

__all__ = ["BlockBuilder", "BlockSettings", "Feed", "FeedSettings", "SensorRow", "block_rows", "decode_rows",
           "feed_key"]


class BlockSettings(BaseModel):
    """The ``sensor/block`` setting of an actuator side (the simulator's, the io-bridge's)."""

    block_rows: int = Field(default=10, ge=1, le=MAX_BLOCK_ROWS,
                            description="samples per sensor/block message (10: 100 blocks/s at 1 kHz)")


class SensorRow(NamedTuple):
    """One row of a :class:`~eha.messages.SensorBlock`, with the attributes of a ``SensorSample``."""

    source: str
    seq: int
    t: float
    dt: float
    p_a: float
    p_b: float
    x: float
    adc_a: int | None
    adc_b: int | None
    encoder: int | None
    applied_u: float
    applied_sol_y: bool
    applied_sol_z: bool
    applied_reply_to: int | None
    armed: bool
    tripped: bool


def block_rows(block: SensorBlock) -> list[SensorRow]:
    """The rows of ``block`` in order (row ``i`` is sample ``block.seq + i``).

    Examples
    --------
    >>> b = BlockBuilder(2)
    >>> b.add(SensorSample(source="sim", seq=7, t=0.007, p_a=1e6, p_b=2e6, x=0.1, dt=1e-3))
    ()
    >>> (block,) = b.add(SensorSample(source="sim", seq=8, t=0.008, p_a=1.5e6, p_b=2e6, x=0.1, dt=1e-3))
    >>> [(r.seq, r.p_a) for r in block_rows(block)]
    [(7, 1000000.0), (8, 1500000.0)]
    """
    n = len(block)
    source, dt, seq = block.source, block.dt, block.seq
    return [SensorRow(source, seq + i, *row) for i, row in enumerate(zip(
        block.times, [dt] * n, block.p_a, block.p_b, block.x, block.adc_a, block.adc_b, block.encoder,
        block.applied_u, block.applied_sol_y, block.applied_sol_z, block.applied_reply_to, block.armed,
        block.tripped))]


class BlockBuilder:
    """Collect consecutive samples of one source into :class:`~eha.messages.SensorBlock` s.

    Parameters
    ----------
    rows : int
        Samples per block. :meth:`add` returns the block when it is full, and the
        block so far when the new sample does not continue it (another source or
        ``dt``, or a ``seq`` that is not the next one); :meth:`flush` returns what
        is left, for the end of a run.
    """

    def __init__(self, rows: int) -> None:
        if not 1 <= rows <= MAX_BLOCK_ROWS:
            raise ValueError(f"a block has 1 to {MAX_BLOCK_ROWS} rows, not {rows}")
        self.rows = rows
        self._cols: dict[str, list] = {c: [] for c in SensorBlock.COLUMNS}
        self._head: SensorSample | None = None
        self._next_seq = 0

    def __len__(self) -> int:
        return len(self._cols["times"])

    def add(self, sample: SensorSample) -> tuple[SensorBlock, ...]:
        """Add ``sample``; the blocks it interrupts and completes (none, one, or with one row each, two)."""
        head = self._head
        done: tuple[SensorBlock, ...] = ()
        if head is not None and (sample.seq != self._next_seq or sample.source != head.source
                                 or sample.dt != head.dt):
            done = (self.flush(),)
        if self._head is None:
            self._head = sample
        cols = self._cols
        cols["times"].append(sample.t)
        for name in SensorBlock.COLUMNS[1:]:
            cols[name].append(getattr(sample, name))
        self._next_seq = sample.seq + 1
        if len(cols["times"]) >= self.rows:
            done += (self.flush(),)
        return done

    def flush(self) -> SensorBlock | None:
        """The rows collected so far as a block (None if there are none); starts a new block."""
        head = self._head
        if head is None:
            return None
        cols, self._cols = self._cols, {c: [] for c in SensorBlock.COLUMNS}
        self._head = None
        # Built from samples this process validated: construct, do not validate them again.
        return SensorBlock.model_construct(schema_=SensorBlock.SCHEMA, version=SCHEMA_VERSION, source=head.source,
                                           seq=head.seq, t=head.t, dt=head.dt, **cols)


#: What a consumer of the sensor samples subscribes to: ``sensor/block`` (the simulator and the
#: io-bridge publish it), or ``sensor/raw`` one sample at a time (a publisher that has no blocks).
Feed = Literal["block", "sample"]


class FeedSettings(BaseModel):
    """The input setting of a consumer that needs every sensor sample (denoiser, fault detector)."""

    feed: Feed = Field(default="block", description="block: sensor/block (one message per block_rows samples); "
                       "sample: sensor/raw, for a publisher of sensor/raw that publishes no blocks")


def feed_key(keys: Keys, feed: Feed) -> str:
    """The key a consumer with ``feed`` subscribes to."""
    return keys.sensor_block if feed == "block" else keys.sensor_raw


def decode_rows(decoder: Decoder, key: str, feed: Feed, payload: bytes) -> list[SensorSample] | list[SensorRow]:
    """The samples of one payload of ``feed``: one, a block's rows, or none (dropped and counted by ``decoder``)."""
    if feed == "block":
        block = decoder.decode(key, SensorBlock, payload)
        return [] if block is None else block_rows(block)
    sample = decoder.decode(key, SensorSample, payload)
    return [] if sample is None else [sample]
