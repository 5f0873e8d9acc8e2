"""FOPID parameter sets: validated models, thesis presets and gain-set files.

The controller of eq 52 is ``G(s) = Kp + Ki s^-lam + Kd s^mu``.  Gains must be
positive and finite; the exponents are bounded to ``[0.01, 1]`` as in the
thesis's search space (Table 5.1).  The thesis's upper gain bound of 200 is
*not* enforced: its own fault-tolerant preset (Table 5.6) has ``Ki = 370``.

Presets
-------
``healthy``
    Table 5.3 "Tuned": Kp 4.50, Ki 81.5, Kd 0.10, mu 0.9187, lam 0.9835.
``faulty``
    Table 5.6 "Further tuned": Kp 10, Ki 370, Kd 4, mu 0.9, lam 0.7.
``pid``
    The classic PID of eq 34 / section 3.4.3 (Kp 4, Ki 80, Kd 0.1) as the
    integer-order special case ``mu = lam = 1``.

Gain-set files map names to parameter sets, e.g. (JSON)::

    {"sets": {"healthy": {"kp": 4.5, "ki": 81.5, "kd": 0.1,
                          "mu": 0.9187, "lam": 0.9835}},
     "meta": {"source": "MNM run 2026-12-14"}}

TOML with the same structure (``[sets.healthy]`` tables) can be read.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["FOPIDParams", "GainSet", "PRESETS", "preset", "load_gain_set", "save_gain_set"]

#: Thesis bounds on the fractional exponents (Table 5.1).
EXPONENT_MIN = 0.01
EXPONENT_MAX = 1.0


class FOPIDParams(BaseModel):
    """Parameters of ``G(s) = Kp + Ki s^-lam + Kd s^mu`` (thesis eq 52).

    Parameters
    ----------
    kp, ki, kd : float
        Proportional, integral and derivative gains (> 0, finite); the
        controller output is in volts for an error in m/s.
    mu : float
        Derivative exponent in ``[0.01, 1]``.
    lam : float
        Integral exponent in ``[0.01, 1]``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kp: float = Field(gt=0.0, allow_inf_nan=False)
    ki: float = Field(gt=0.0, allow_inf_nan=False)
    kd: float = Field(gt=0.0, allow_inf_nan=False)
    mu: float = Field(ge=EXPONENT_MIN, le=EXPONENT_MAX, allow_inf_nan=False)
    lam: float = Field(ge=EXPONENT_MIN, le=EXPONENT_MAX, allow_inf_nan=False)


PRESETS: dict[str, FOPIDParams] = {
    "healthy": FOPIDParams(kp=4.50, ki=81.5, kd=0.10, mu=0.9187, lam=0.9835),
    "faulty": FOPIDParams(kp=10.0, ki=370.0, kd=4.0, mu=0.9, lam=0.7),
    "pid": FOPIDParams(kp=4.0, ki=80.0, kd=0.1, mu=1.0, lam=1.0),
}


def preset(name: str) -> FOPIDParams:
    """Return a named preset (``healthy``, ``faulty`` or ``pid``)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise KeyError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}") from None


class GainSet(BaseModel):
    """A file of named FOPID parameter sets with free-form metadata."""

    model_config = ConfigDict(extra="forbid")

    sets: dict[str, FOPIDParams] = Field(min_length=1)
    meta: dict[str, Any] = Field(default_factory=dict)


def load_gain_set(path: str | Path) -> GainSet:
    """Read and validate a gain-set file (``.json`` or ``.toml``).

    Raises
    ------
    ValueError
        For an unknown suffix; :class:`pydantic.ValidationError` for bad
        content.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".json":
        data = json.loads(path.read_text(encoding="utf-8"))
    elif suffix == ".toml":
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    else:
        raise ValueError(f"gain-set file must be .json or .toml, got {path.name!r}")
    return GainSet.model_validate(data)


def save_gain_set(path: str | Path, gain_set: GainSet) -> None:
    """Write a gain-set file as JSON (the standard library cannot write TOML)."""
    path = Path(path)
    if path.suffix.lower() != ".json":
        raise ValueError(f"gain-set files are written as .json, got {path.name!r}")
    path.write_text(json.dumps(gain_set.model_dump(mode="json"), indent=2) + "\n", encoding="utf-8")
