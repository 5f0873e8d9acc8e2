"""EHA plant model (thesis ch. 2): hydraulics, linkage, faults and sensors.

Public API
----------
PlantParams, leakage_coeff_from_lpm, leakage_lpm_from_coeff
    Validated parameter set and leakage-fault conversions (:mod:`.params`).
EHAPlant, updfcn, plant_flows, rk4_advance, rest_state
    Nonlinear model and its fixed-step integrator (:mod:`.model`).
SensorConfig, SensorModel and the code <-> physical conversions
    Pressure transducers, ADC, encoder and noise (:mod:`.sensors`).
"""

from eha.plant.model import (
    N_INPUTS,
    N_STATES,
    X_OMEGA,
    X_PA,
    X_PB,
    X_POS,
    X_VEL,
    EHAPlant,
    gravity_force,
    n_substeps,
    plant_flows,
    rest_state,
    rk4_advance,
    stable_substep,
    step_state,
    stiffest_rate,
    updfcn,
)
from eha.plant.params import (
    LPM,
    PSI,
    PlantParams,
    leakage_coeff_from_lpm,
    leakage_lpm_from_coeff,
)
from eha.plant.sensors import (
    SensorConfig,
    SensorModel,
    code_to_pressure,
    codes_to_pressure,
    count_to_position,
    counts_to_position,
    position_to_count,
    positions_to_counts,
    pressure_to_code,
    pressure_to_codes,
)

__all__ = [
    "LPM",
    "N_INPUTS",
    "N_STATES",
    "PSI",
    "X_OMEGA",
    "X_PA",
    "X_PB",
    "X_POS",
    "X_VEL",
    "EHAPlant",
    "PlantParams",
    "SensorConfig",
    "SensorModel",
    "code_to_pressure",
    "codes_to_pressure",
    "count_to_position",
    "counts_to_position",
    "gravity_force",
    "leakage_coeff_from_lpm",
    "leakage_lpm_from_coeff",
    "n_substeps",
    "plant_flows",
    "position_to_count",
    "positions_to_counts",
    "pressure_to_code",
    "pressure_to_codes",
    "rest_state",
    "rk4_advance",
    "stable_substep",
    "step_state",
    "stiffest_rate",
    "updfcn",
]
