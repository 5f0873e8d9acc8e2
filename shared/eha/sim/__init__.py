"""Fast in-process simulation: plant + sensors + estimator + controller + valve.

:func:`eha.sim.closed_loop.run_closed_loop` runs the whole loop in one numba
kernel (see its module docstring); :class:`eha.sim.closed_loop.ClosedLoopSim`
is its resumable form, and :func:`eha.sim.scenario.run_scenario` runs named
scenarios with the online fault-detection path.
"""

from eha.sim.closed_loop import (
    ClosedLoopResult,
    ClosedLoopSim,
    FaultEvent,
    FaultTolerantPair,
    run_closed_loop,
)

__all__ = ["ClosedLoopResult", "ClosedLoopSim", "FaultEvent", "FaultTolerantPair", "run_closed_loop"]
