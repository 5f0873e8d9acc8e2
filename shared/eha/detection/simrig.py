"""Simulated-rig experiments for calibrating and validating the detector.

The thesis's experiments (chapter 4): repeated dig-and-dump references at
loads 163 and 367 kg, healthy for about 210 s and then an internal leakage
for 390 s.  :func:`simulate` runs them on the fast in-process closed loop
(:func:`eha.sim.run_closed_loop`, PID of eq. 34 in reference mode) and
:func:`scenario_signal` returns the monitored signal a calibration names,
from the *measured* traces (ADC pressures with their noise, encoder
position).  Everything is seeded and pure.
"""

from __future__ import annotations

import numpy as np

from eha.control.profiles import dig_and_dump
from eha.plant import PlantParams
from eha.sim import FaultEvent, run_closed_loop

from .calibration import calibrate
from .dof import thesis_lab_rig
from .signals import monitored_signal

__all__ = ["LOADS", "calibrate_simulated", "repeated_reference", "simulate", "scenario_signal"]

#: Loads of the healthy calibration set, kg (empty, and the thesis's two loads).
LOADS = (0.0, 163.0, 367.0)


def repeated_reference(duration, rate_hz=1000.0):
    """Dig-and-dump profile (section 5.3) repeated to ``duration`` s, sampled."""
    _, v = dig_and_dump().sample(rate_hz)
    n = int(round(duration * rate_hz))
    return np.tile(v, -(-n // v.size))[:n]


def simulate(load, seed, duration, faults=(), rate_hz=1000.0, sensors=None):
    """One closed-loop run on the repeated profile.

    Parameters
    ----------
    load : float
        Load mass, kg.
    seed : int
        Sensor-noise seed.
    duration : float
        Length, s.
    faults : sequence of tuple or FaultEvent
        ``(t, kind, value)`` as :class:`eha.sim.FaultEvent`.
    rate_hz : float, optional
        Loop and sampling rate.
    sensors : eha.plant.SensorConfig, optional
        Measurement chain (default: the identified one, ``docs/model.md``).

    Returns
    -------
    eha.sim.ClosedLoopResult
    """
    ev = [f if isinstance(f, FaultEvent) else FaultEvent(*f) for f in faults]
    return run_closed_loop(repeated_reference(duration, rate_hz), PlantParams(m_load=load),
                           rate_hz=rate_hz, seed=seed, faults=ev, sensors=sensors)


def scenario_signal(signal, load, seed, duration, faults=(), rate_hz=1000.0, sensors=None):
    """Monitored signal of one simulated run (see :func:`simulate`)."""
    r = simulate(load, seed, duration, faults, rate_hz, sensors)
    return monitored_signal(signal, 1.0 / rate_hz, p_a=r.p_a_meas, p_b=r.p_b_meas, x=r.x_meas)


def calibrate_simulated(signal="p_b", seeds=(0, 1, 2), duration=300.0, loads=LOADS,
                        fault_lpm=7.0, fault_loads=(163.0, 367.0), target_dof=0.8,
                        quantile=0.99, margin=0.1, sensors=None, created=None, on_run=None):
    """Calibrate the DoF of the simulated rig from healthy runs.

    Thresholds come from healthy runs at every load and seed.  ``C_DoF``
    maps a stated reference fault (``fault_lpm`` at 3 MPa from t = 0, at
    ``fault_loads``, seed ``max(seeds) + 1``) to ``target_dof`` (thesis
    5.4.3: about 0.8 at 7 L/min) and fixes the directions
    (:func:`eha.detection.calibration.infer_directions`).  If that fault
    does not raise all three components (it is not detectable with healthy
    thresholds) the calibration is healthy-only: ``C_DoF = 1`` and every
    direction "above" (eqs 38/39).

    Returns
    -------
    model : DegreeOfFault
    note : str
        How ``C_DoF`` was obtained (also in ``model.source``).

    ``on_run(done, total)``, if given, is called after each simulated run (progress display).
    """
    base = thesis_lab_rig().model_copy(update={"signal": signal})
    total = len(loads) * len(seeds) + (len(fault_loads) if fault_lpm else 0)
    done = 0

    def ran(x):
        nonlocal done
        done += 1
        if on_run is not None:
            on_run(done, total)
        return x

    healthy = [ran(scenario_signal(signal, load, s, duration, sensors=sensors))
               for load in loads for s in seeds]
    src = (f"simulated rig, signal {signal}, healthy loads {tuple(loads)} kg, "
           f"seeds {tuple(seeds)}, {duration:g} s each")
    kw = dict(settings=base, quantile=quantile, margin=margin, created=created)
    if fault_lpm:
        ref = (0.0, "leakage_lpm", float(fault_lpm))
        fault = [ran(scenario_signal(signal, load, max(seeds) + 1, duration, [ref], sensors=sensors))
                 for load in fault_loads]
        note = f"reference fault {fault_lpm:g} L/min -> DoF {target_dof:g}"
        try:
            return calibrate(healthy, 1e-3, fault, target_dof, source=f"{src}; {note}", **kw), note
        except ValueError as err:
            note = f"healthy only, C_DoF = 1: {fault_lpm:g} L/min not detectable ({err})"
    else:
        note = "healthy only, C_DoF = 1"
    return calibrate(healthy, 1e-3, source=f"{src}; {note}", **kw), note


def flow_record(result):
    """The signals of a closed-loop run that the flow balance needs (applied command, measured signals)."""
    return dict(u=result.u, sol_y=result.sol_y, sol_z=result.sol_z, x=result.x_meas,
                p_a=result.p_a_meas, p_b=result.p_b_meas)


def calibrate_flow_simulated(seeds=(0, 1, 2), duration=300.0, loads=LOADS, sensors=None, created=None, **kw):
    """Flow-balance calibration from healthy simulator runs (the packaged default).

    The plate data are those of the simulated rig (:class:`~eha.plant.PlantParams`);
    ``kw`` goes to :func:`~eha.detection.flow_balance.calibrate_flow_balance`.
    """
    from .flow_balance import FlowBalanceSettings, calibrate_flow_balance

    settings = FlowBalanceSettings.from_plant(PlantParams())
    records = [flow_record(simulate(load, seed, duration, sensors=sensors)) for load in loads for seed in seeds]
    src = (f"simulated rig, healthy repeated dig-and-dump under PID, loads {list(loads)} kg, seeds {list(seeds)}, "
           f"{duration:g} s each")
    return calibrate_flow_balance(records, 1e-3, settings, source=src, created=created, **kw)
