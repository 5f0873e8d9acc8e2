"""Healthy-data calibration of the Degree of Fault (thesis Table 4.4, section 5.4.3).

The thesis determined Table 4.4 "experimentally by conducting several
experiments for the healthy system and averaging the results"; a simulated
or different rig needs its own numbers (ERRATA).  This module derives them:

* Indicators: :func:`eha.detection.dof.degree_of_fault_trajectory` of every
  healthy recording, i.e. the nine indicators at every fractal point once both
  windows are full, pooled over recordings.
* Thresholds (decision): for a measure whose fault direction is "above", each
  threshold is the ``quantile`` (default 0.99) of its healthy distribution
  times ``1 + margin`` (default 0.1); for "below", the ``1 - quantile``
  quantile times ``1 - margin``.  Averages (as in the thesis) would put half
  of the healthy windows above threshold, so every component would be
  positive half of the time and only the AND of eq. 41 would keep the DoF at
  zero; a high quantile with a margin makes each component zero on healthy
  data on its own, with a margin for rigs and loads not in the healthy set.
* Directions: inferred per measure from the reference fault when one is
  given (:func:`infer_directions`), since the ERRATA leaves eq. 40's
  direction to the data: the side on which the fault leaves the healthy
  band further.
* ``C_DoF``: the normalisation that maps the median raw product
  ``DoF_sigma * DoF_l * DoF_4`` over a reference fault recording (its ready
  windows) to a stated DoF; the thesis reports ~0.8 at 7 L/min (5.4.3).

All functions are pure; the model round-trips through JSON with
``model.model_dump_json()`` / ``DegreeOfFault.model_validate_json``.
"""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np

from .dof import (
    DegreeOfFault,
    MeasureThresholds,
    degree_of_fault,
    component,
    degree_of_fault_trajectory,
    thesis_lab_rig,
)

__all__ = [
    "calibrate",
    "ready_indicators",
    "infer_directions",
    "normalisation_constant",
    "thresholds_from_indicators",
]


def ready_indicators(recordings, dt, settings):
    """Pooled indicators of recordings at every ready fractal point.

    Parameters
    ----------
    recordings : sequence of array_like
        Recordings of the monitored signal (each long enough to fill
        both windows: ``(fd_window - 1) * fd_hop + fd_frame_len`` and
        ``d4_frame_samples`` samples plus the wavelet support).
    dt : float
        Sampling interval.
    settings : DegreeOfFault
        Supplies the measurement settings (its thresholds are not used).

    Returns
    -------
    numpy.ndarray, shape (n, 9)
        Ordered as ``eha.detection.dof.INDICATOR_NAMES``.
    """
    rows = []
    for x in recordings:
        tr = degree_of_fault_trajectory(x, dt, settings)
        rows.append(tr.indicators[tr.ready])
    ind = np.concatenate(rows) if rows else np.empty((0, 9))
    if ind.shape[0] == 0:
        raise ValueError("no recording is long enough to fill the indicator windows")
    return ind


def thresholds_from_indicators(ind, direction="above", quantile=0.99, margin=0.1):
    """Thresholds ``(M, A, V)`` of one measure from its healthy indicators.

    Parameters
    ----------
    ind : array_like, shape (n, 3)
        Healthy ``(|mean|, abs max, var)`` samples of the measure.
    direction : {"above", "below"}
    quantile : float, optional
        High quantile of the healthy distribution (default 0.99).
    margin : float, optional
        Relative margin beyond the quantile (default 0.1).

    Returns
    -------
    MeasureThresholds
    """
    ind = np.asarray(ind, dtype=np.float64)
    ind = ind[np.isfinite(ind).all(axis=1)]
    if ind.shape[0] == 0:
        raise ValueError("no finite healthy indicator")
    if direction == "above":
        thr = np.quantile(ind, quantile, axis=0) * (1.0 + margin)
    else:
        thr = np.quantile(ind, 1.0 - quantile, axis=0) * (1.0 - margin)
    if not np.all(thr > 0):
        raise ValueError(f"healthy thresholds must be positive, got {thr}")
    return MeasureThresholds(mean=thr[0], amax=thr[1], var=thr[2], direction=direction)


def infer_directions(ind_healthy, ind_fault, quantile=0.99, margin=0.1):
    """Direction of each measure from healthy and reference-fault indicators.

    ERRATA: the direction of eq. 40 (and, on a model, of eqs 38/39) must be
    resolved from data.  For each measure, thresholds are derived from the
    healthy indicators in both directions (:func:`thresholds_from_indicators`)
    and the direction kept is the one in which the median component
    (eqs 38-40) of the reference fault is larger, i.e. the side on which the
    fault leaves the healthy band further.  If the fault stays inside the band
    both ways, "above" (eqs 38/39) is kept.

    Parameters
    ----------
    ind_healthy, ind_fault : array_like, shape (n, 9)
        Indicators at ready points (:func:`ready_indicators`).
    quantile, margin : float, optional
        As in :func:`thresholds_from_indicators`.

    Returns
    -------
    tuple of str
        Directions for ``sigma``, ``l`` and ``d4``.
    """
    h = np.asarray(ind_healthy, dtype=np.float64)
    f = np.asarray(ind_fault, dtype=np.float64)
    out = []
    for m in range(3):
        cols = slice(3 * m, 3 * m + 3)
        score = {}
        for d in ("above", "below"):
            try:
                thr = thresholds_from_indicators(h[:, cols], d, quantile, margin)
            except ValueError:
                # e.g. a zero low quantile: no usable band on that side.
                score[d] = -np.inf
                continue
            score[d] = float(np.median(component(f[:, cols], thr)))
        out.append("below" if score["below"] > score["above"] else "above")
    return tuple(out)


def normalisation_constant(ind_fault, model, target_dof=0.8):
    """``C_DoF`` mapping the median raw product on a reference fault to ``target_dof``.

    Parameters
    ----------
    ind_fault : array_like, shape (n, 9)
        Indicators of the reference fault recording(s) at ready points.
    model : DegreeOfFault
        Thresholds to use (its ``c_dof`` is ignored).
    target_dof : float, optional
        DoF the reference fault should map to (default 0.8: 7 L/min, thesis
        section 5.4.3).

    Returns
    -------
    float
    """
    ind = np.asarray(ind_fault, dtype=np.float64)
    unit = model.model_copy(update={"c_dof": 1.0})
    raw, _ = degree_of_fault(ind[:, 0:3], ind[:, 3:6], ind[:, 6:9], unit)
    med = float(np.median(raw)) if raw.size else 0.0
    if not med > 0:
        raise ValueError("the reference fault does not raise all three components on "
                         "the median window: it is not detectable with these thresholds")
    return target_dof / med


def calibrate(healthy, dt, fault=None, target_dof=0.8, settings=None,
              directions=None, quantile=0.99, margin=0.1,
              source="healthy calibration", created=None):
    """Derive a :class:`~eha.detection.dof.DegreeOfFault` from recordings.

    Parameters
    ----------
    healthy : sequence of array_like
        Healthy recordings.
    dt : float
        Sampling interval.
    fault : sequence of array_like, optional
        Reference fault recordings for ``C_DoF``; without them ``C_DoF = 1``.
    target_dof : float, optional
        DoF of the reference fault (default 0.8).
    settings : DegreeOfFault, optional
        Measurement settings (default: those of the thesis, 1024/512/60,
        db8 level 4, 16384 samples).
    directions : tuple of str, optional
        Directions for ``sigma``, ``l`` and ``d4``.  Default: inferred from
        the reference fault with :func:`infer_directions`, or all "above"
        (eqs 38/39, section 4.3.1) without one.
    quantile, margin : float, optional
        See :func:`thresholds_from_indicators`.
    source : str, optional
        Description stored in the model.
    created : datetime, optional
        Timestamp stored in the model (callers pass the clock: library code
        does not read it).  Default: the Unix epoch.

    Returns
    -------
    DegreeOfFault
    """
    base = settings if settings is not None else thesis_lab_rig()
    ind = ready_indicators(healthy, dt, base)
    ind_fault = ready_indicators(fault, dt, base) if fault else None
    if directions is None:
        directions = (infer_directions(ind, ind_fault, quantile, margin) if fault
                      else ("above",) * 3)
    model = base.model_copy(update={
        "sigma": thresholds_from_indicators(ind[:, 0:3], directions[0], quantile, margin),
        "length": thresholds_from_indicators(ind[:, 3:6], directions[1], quantile, margin),
        "d4": thresholds_from_indicators(ind[:, 6:9], directions[2], quantile, margin),
        "c_dof": 1.0,
        "source": source,
        "created": created if created is not None else datetime(1970, 1, 1, tzinfo=timezone.utc),
    })
    if fault:
        model = model.model_copy(update={
            "c_dof": normalisation_constant(ind_fault, model, target_dof)})
    # Re-validate: model_copy does not run validators.
    return DegreeOfFault.model_validate(model.model_dump())
