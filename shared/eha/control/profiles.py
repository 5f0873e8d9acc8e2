"""Velocity reference profiles evaluated at time ``t``.

A profile is a callable ``profile(t) -> v_ref`` (scalar or array ``t``) with
a ``duration``; :meth:`sample` gives the array at a loop rate.  Provided:

* :func:`dig_and_dump` - the four-pulse "dig and dump" task of section 5.3
  (0.05 m/s; 0.07 m/s variant via ``speed``);
* :func:`step_profile` - one velocity step;
* :class:`TabulatedProfile` - user (time, velocity) table, e.g. from a CSV.

Four-pulse timing (the thesis gives none; decision documented in
docs/model.md): from home, ``+v`` (raise on one side), ``-v`` (back to home),
``-v`` (raise on the other side), ``+v`` (back home), each pulse
``pulse_s = 2 s`` long, separated and framed by ``rest_s = 2 s`` rests.  The
net displacement is zero, the excursion ``v pulse_s`` = 0.10 m at 0.05 m/s
(0.14 m at 0.07 m/s) stays inside the +-0.25 m stroke, and the task runs
through all four quadrants of Fig. 2.5 (resistive and assistive load on both
sides of the vertical), so every solenoid transition occurs.

References
----------
.. [1] Thesis, section 5.3 (four pulses of 0.05 m/s, Figs 5.4-5.6).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


class PulseTrain(BaseModel):
    """Piecewise-constant velocity pulses with optional linear ramps.

    Each pulse is ``(t_start, duration, velocity)``; pulses must not overlap.
    With ``ramp_s > 0`` each edge is a linear ramp of that length centred on
    the nominal edge (the displacement of every pulse stays ``velocity *
    duration``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    pulses: tuple[tuple[float, float, float], ...]
    duration: float = Field(gt=0, description="Total profile length, s.")
    ramp_s: float = Field(0.0, ge=0, description="Edge ramp length, s.")

    @model_validator(mode="after")
    def _check(self) -> PulseTrain:
        end = -np.inf
        for t0, d, _v in sorted(self.pulses):
            if d <= self.ramp_s:
                raise ValueError("each pulse must be longer than the ramp")
            if t0 - 0.5 * self.ramp_s < end or t0 - 0.5 * self.ramp_s < 0.0:
                raise ValueError("pulses overlap or start before t = 0")
            end = t0 + d + 0.5 * self.ramp_s
        if end > self.duration:
            raise ValueError("pulses extend beyond the profile duration")
        return self

    def __call__(self, t):
        if np.ndim(t) == 0:
            return self._at(float(t))
        t = np.asarray(t, dtype=np.float64)
        v = np.zeros_like(t)
        for t0, d, vel in self.pulses:
            if self.ramp_s > 0.0:
                h = 0.5 * self.ramp_s
                rise = np.clip((t - (t0 - h)) / self.ramp_s, 0.0, 1.0)
                fall = np.clip((t - (t0 + d - h)) / self.ramp_s, 0.0, 1.0)
                v = v + vel * (rise - fall)
            else:
                v = v + np.where((t >= t0) & (t < t0 + d), vel, 0.0)
        return v if v.ndim else float(v)

    def _at(self, t: float) -> float:
        """Scalar evaluation without numpy: the controller calls this once per sample."""
        v = 0.0
        ramp = self.ramp_s
        for t0, d, vel in self.pulses:
            if ramp > 0.0:
                h = 0.5 * ramp
                rise = min(max((t - (t0 - h)) / ramp, 0.0), 1.0)
                fall = min(max((t - (t0 + d - h)) / ramp, 0.0), 1.0)
                v = v + vel * (rise - fall)
            elif t0 <= t < t0 + d:
                v = v + vel
        return v

    def sample(self, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """``(t, v_ref)`` at ``rate_hz`` over ``[0, duration)``."""
        t = np.arange(int(round(self.duration * rate_hz))) / rate_hz
        return t, self(t)

    def repeated(self, n: int) -> PulseTrain:
        """The profile ``n`` times back to back (a work cycle repeated)."""
        if n < 1:
            raise ValueError("n must be >= 1")
        pulses = tuple((t0 + k * self.duration, d, v) for k in range(n) for t0, d, v in self.pulses)
        return PulseTrain(pulses=pulses, duration=n * self.duration, ramp_s=self.ramp_s)

    @property
    def displacement(self) -> float:
        """Net displacement commanded by the profile, m."""
        return float(sum(d * v for _t0, d, v in self.pulses))

    def excursion(self, rate_hz: float = 1000.0) -> tuple[float, float]:
        """Smallest and largest commanded position from home, m."""
        t, v = self.sample(rate_hz)
        x = np.concatenate([[0.0], np.cumsum(v) / rate_hz])
        return float(x.min()), float(x.max())


def dig_and_dump(speed: float = 0.05, pulse_s: float = 2.0, rest_s: float = 2.0,
                 ramp_s: float = 0.0) -> PulseTrain:
    """Four-pulse dig-and-dump profile of section 5.3 (+v, -v, -v, +v).

    Parameters
    ----------
    speed : float
        Pulse magnitude, m/s (0.05 in Figs 5.4/5.5, 0.07 in Fig 5.6).
    pulse_s, rest_s : float
        Pulse and rest lengths, s.
    ramp_s : float
        Edge ramp length, s (0: rectangular pulses).

    Examples
    --------
    >>> p = dig_and_dump()
    >>> p.duration, p.displacement, p(3.0), p(5.0)
    (18.0, 0.0, 0.05, 0.0)
    """
    signs = (1.0, -1.0, -1.0, 1.0)
    pulses = tuple(
        (rest_s + k * (pulse_s + rest_s), pulse_s, s * speed) for k, s in enumerate(signs)
    )
    return PulseTrain(pulses=pulses, duration=rest_s + 4 * (pulse_s + rest_s), ramp_s=ramp_s)


def step_profile(speed: float, t_step: float = 1.0, length_s: float = 3.0,
                 duration: float | None = None) -> PulseTrain:
    """One velocity step of ``speed`` from ``t_step`` lasting ``length_s``."""
    total = duration if duration is not None else t_step + length_s + 1.0
    return PulseTrain(pulses=((t_step, length_s, speed),), duration=total)


def read_two_columns(text: str, what: str) -> list[tuple[float, float]]:
    """``time,value`` CSV rows as float pairs; blank lines and one non-numeric header are skipped."""
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    if rows:
        try:
            float(rows[0][0])
        except ValueError:
            rows = rows[1:]
    try:
        return [(float(r[0]), float(r[1])) for r in rows]
    except (ValueError, IndexError) as exc:
        raise ValueError(f"malformed {what} CSV row: {exc}") from None


class TabulatedProfile(BaseModel):
    """User velocity profile: linear interpolation of a (time, velocity) table.

    Times must start at 0, increase strictly and be finite; velocities must be
    finite and within ``+-v_max``.  The profile is 0 after the last time.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    times: tuple[float, ...]
    velocities: tuple[float, ...]
    v_max: float = Field(0.1, gt=0, description="Largest admissible |velocity|, m/s.")

    @field_validator("times", "velocities")
    @classmethod
    def _finite(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not np.all(np.isfinite(v)):
            raise ValueError("profile values must be finite")
        return v

    @model_validator(mode="after")
    def _check(self) -> TabulatedProfile:
        t = np.asarray(self.times)
        if t.size < 2 or t.size != len(self.velocities):
            raise ValueError("need >= 2 (time, velocity) rows of equal length")
        if t[0] != 0.0:
            raise ValueError("profile must start at t = 0")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError("times must increase strictly")
        if np.max(np.abs(self.velocities)) > self.v_max:
            raise ValueError(f"|velocity| exceeds v_max = {self.v_max} m/s")
        return self

    @property
    def duration(self) -> float:
        """Last time of the table, s."""
        return float(self.times[-1])

    def __call__(self, t):
        t = np.asarray(t, dtype=np.float64)
        v = np.interp(t, self.times, self.velocities, left=0.0, right=0.0)
        return v if v.ndim else float(v)

    def sample(self, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """``(t, v_ref)`` at ``rate_hz`` over ``[0, duration)``."""
        t = np.arange(int(round(self.duration * rate_hz))) / rate_hz
        return t, self(t)

    @classmethod
    def from_csv_text(cls, text: str, v_max: float = 0.1) -> TabulatedProfile:
        """Parse ``time,velocity`` rows (an optional non-numeric header is skipped)."""
        data = read_two_columns(text, "profile")
        if not data:
            raise ValueError("profile CSV has no data rows")
        t, v = zip(*data)
        return cls(times=t, velocities=v, v_max=v_max)

    @classmethod
    def from_csv(cls, path: str | Path, v_max: float = 0.1) -> TabulatedProfile:
        """Read a ``time,velocity`` CSV file (see :meth:`from_csv_text`)."""
        return cls.from_csv_text(Path(path).read_text(), v_max=v_max)
