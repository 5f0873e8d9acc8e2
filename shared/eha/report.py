"""The run report of a recording: figures on one time axis and the table of a thesis chapter's run.

:func:`run_metrics` computes the table from a recording's arrays (any format,
:func:`eha.recordings.load_any`); :func:`report_figure` draws, on one shared
time axis [s]: velocity tracking (reference and measured velocity, mm/s),
chamber pressures (MPa), motor command (V), the Degree of Fault with the
latched ``DoF_set``, and the flow-balance leak estimate (L/min) with the
detection threshold and, from a simulator, the true leak flow; vertical lines
mark the fault onset, the first detection, the latch and every guard trip.
:func:`write_report` writes one self-contained file: HTML with the figure
embedded as a base64 PNG, or a PDF (matplotlib ``PdfPages``: the figure
page, then the table page).

Definitions of the table (all from the recording):

- the **run** is the set of ``control_status`` rows whose mode is not
  ``idle``; its tracking error is ``reference - velocity`` (m/s);
- **fault onset**: ``--fault-at`` if given, else the first ``sim_truth`` row
  with a non-zero leak coefficient or a bulk modulus changed from its first
  value; RMSE before/after split the run there;
- **detection delay**: first ``fault_dof`` row with ``detected`` at or after
  the onset, minus the onset; **latch time**: first run row with ``latched``;
- **late commands**: the actuator's own ``late_commands`` counter (simulator
  or io-bridge: a command that arrived for a step already taken, while armed),
  as carried by every recorded ``actuator_state`` since contract field
  ``late_commands``: its increase from the last state at or before the run's
  start to the first state at or after its end (a restarted actuator's count
  starts again from zero).  ``None`` ("not recorded") when the recording has
  no such state (an older recording, or ``actuator_state`` not recorded): no
  other figure stands in for it.
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import __version__
from .recording import Manifest

__all__ = ["report_figure", "run_metrics", "write_report"]


def _rows(data: Mapping[str, NDArray], name: str) -> NDArray | None:
    table = data.get(name)
    return table if table is not None and len(table) else None


def fault_onset(data: Mapping[str, NDArray]) -> float | None:
    """First sample time at which the simulator's truth shows a fault (None without truth or fault)."""
    truth = _rows(data, "sim_truth")
    if truth is None:
        return None
    faulty = (truth["leakage_coeff"] > 0) | (truth["bulk_modulus"] != truth["bulk_modulus"][0])
    return float(truth["t"][np.argmax(faulty)]) if faulty.any() else None


def _rmse(err: NDArray) -> float:
    return float(np.sqrt(np.mean(err ** 2))) if err.size else math.nan


def run_metrics(data: Mapping[str, NDArray], fault_at: float | None = None,
                dp_ref_pa: float | None = None) -> dict[str, Any]:
    """The report's table: see the module docstring for each definition. NaN where not computable.

    ``dp_ref_pa`` is the pressure drop at which the flow balance states a leak (its calibration's
    ``settings.dp_ref``; default: the packaged settings'), the unit of the true leak beside it.
    """
    if dp_ref_pa is None:
        from .detection.flow_balance import FlowBalanceSettings

        dp_ref_pa = FlowBalanceSettings().dp_ref
    out: dict[str, Any] = {"leak_dp_ref_pa": dp_ref_pa}
    onset = fault_at if fault_at is not None else fault_onset(data)
    out["fault_onset_s"] = math.nan if onset is None else onset
    status = _rows(data, "control_status")
    run = status[status["mode"] != "idle"] if status is not None else None
    if run is not None and len(run):
        err = run["reference"] - run["velocity"]
        out["run_s"] = (float(run["t"][0]), float(run["t"][-1]))
        out["profile"] = ", ".join(sorted(set(run["profile"].tolist()) - {""})) or "-"
        out["modes"] = ", ".join(sorted(set(run["mode"].tolist())))
        out["rmse_m_s"] = _rmse(err)
        before = run["t"] < onset if onset is not None else np.ones(len(run), bool)
        out["rmse_before_fault_m_s"] = _rmse(err[before])
        out["rmse_after_fault_m_s"] = _rmse(err[~before]) if onset is not None else math.nan
        out["max_abs_u_V"] = float(np.max(np.abs(run["u"])))
        latched = run["latched"]
        out["latch_t_s"] = float(run["t"][np.argmax(latched)]) if latched.any() else math.nan
        out["dof_set"] = float(run["dof_set"].max())
    dof = _rows(data, "fault_dof")
    if dof is not None:
        live = dof[~dof["dormant"]]
        hit = live["detected"] & (live["t"] >= (onset if onset is not None else -math.inf))
        out["first_detection_t_s"] = float(live["t"][np.argmax(hit)]) if hit.any() else math.nan
        out["detection_delay_s"] = (out["first_detection_t_s"] - onset) if onset is not None else math.nan
        out["false_detections_before_fault"] = int((live["detected"] & (live["t"] < onset)).sum()) \
            if onset is not None else 0
    raw = _rows(data, "sensor_raw")
    state = _rows(data, "actuator_state")
    if run is not None and len(run):
        if raw is not None:
            out["run_samples"] = int(((raw["t"] >= out["run_s"][0]) & (raw["t"] <= out["run_s"][1])).sum())
        out["late_commands"] = late_commands(state, *out["run_s"])
    if state is not None:
        trips = np.flatnonzero(np.diff(state["tripped"].astype(int), prepend=0) == 1)
        out["trips"] = [(float(state["t"][i]), str(state["reason"][i])) for i in trips]
    truth = _rows(data, "sim_truth")
    if truth is not None:
        out["load_mass_kg"] = float(np.median(truth["load_mass"]))
        # The plant's leak flow is signed (a -> b); the detector states a leak as the flow it would
        # pass at dp_ref, which the simulator's coefficient gives directly (Q = K_l ssqrt(p_a - p_b)).
        out["max_true_leak_lpm"] = float(np.max(np.abs(truth["leakage_flow"])) * 6e4)
        out["true_leak_at_dp_ref_lpm"] = float(np.max(truth["leakage_coeff"]) * math.sqrt(dp_ref_pa) * 6e4)
    return out


def late_commands(state: NDArray | None, t0: float, t1: float) -> int | None:
    """Increase of the actuators' ``late_commands`` counter over ``[t0, t1]`` (None: not recorded).

    Per source, from its last counted state at or before ``t0`` (else its
    first) to its first at or after ``t1`` (else its last); a drop in the count
    is a restart, after which the count is new.
    """
    if state is None or "late_commands" not in (state.dtype.names or ()):
        return None
    counted = state[np.isfinite(state["late_commands"].astype(float))]
    total, found = 0, False
    for source in np.unique(counted["source"]):
        rows = counted[counted["source"] == source]
        before, after = np.flatnonzero(rows["t"] <= t0), np.flatnonzero(rows["t"] >= t1)
        first = int(before[-1]) if before.size else 0
        last = int(after[0]) if after.size else len(rows) - 1
        n = rows["late_commands"][first:last + 1].astype(float)
        if n.size == 0:  # sample time not monotonic (a restarted source) and nothing in between
            continue
        step = np.diff(n)
        total += int(np.where(step >= 0, step, n[1:]).sum())
        found = True
    return total if found else None


def _events(ax, metrics: Mapping[str, Any], label: bool) -> None:
    marks = [("fault_onset_s", "fault", "tab:red", "-"), ("first_detection_t_s", "detected", "tab:purple", "--"),
             ("latch_t_s", "latched", "tab:green", "-.")]
    for key, text, color, style in marks:
        t = metrics.get(key, math.nan)
        if math.isfinite(t):
            ax.axvline(t, color=color, ls=style, lw=1.0, label=text if label else None)
    for i, (t, _) in enumerate(metrics.get("trips", [])):
        ax.axvline(t, color="black", ls=":", lw=1.2, label="guard trip" if label and i == 0 else None)


def _decimate(t: NDArray, *ys: NDArray, limit: int = 20000):
    """Every k-th point so that a long run draws fast; min/max envelopes are not needed at this size."""
    step = max(1, len(t) // limit)
    return (t[::step], *(y[::step] for y in ys))


def report_figure(data: Mapping[str, NDArray], metrics: Mapping[str, Any], threshold_lpm: float | None):
    """The five panels on one time axis (matplotlib Figure)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 12), layout="constrained")
    axes = fig.subplots(5, 1, sharex=True)
    status = _rows(data, "control_status")
    run = status[status["mode"] != "idle"] if status is not None else None
    ax = axes[0]
    if run is not None and len(run):
        t, r, v = _decimate(run["t"], run["reference"], run["velocity"])
        ax.plot(t, r * 1e3, color="tab:gray", lw=1.0, label="reference")
        ax.plot(t, v * 1e3, color="tab:blue", lw=0.8, label="velocity")
    ax.set_ylabel("velocity [mm/s]")
    ax.set_title("tracking")
    ax = axes[1]
    raw = _rows(data, "sensor_raw")
    if raw is not None:
        t, pa, pb = _decimate(raw["t"], raw["p_a"], raw["p_b"])
        ax.plot(t, pa / 1e6, lw=0.6, label="p_a (cap side)")
        ax.plot(t, pb / 1e6, lw=0.6, label="p_b (rod side)")
    ax.set_ylabel("pressure [MPa]")
    ax.set_title("chamber pressures (sensor/raw)")
    ax = axes[2]
    cmd = _rows(data, "actuator_command")
    if cmd is not None:
        t, u = _decimate(cmd["t"], cmd["u"])
        ax.plot(t, u, color="tab:orange", lw=0.6, label="u")
    elif run is not None and len(run):
        t, u = _decimate(run["t"], run["u"])
        ax.plot(t, u, color="tab:orange", lw=0.6, label="u (control status)")
    ax.set_ylabel("motor command [V]")
    ax.set_title("command")
    dof = _rows(data, "fault_dof")
    ax = axes[3]
    if dof is not None:
        ax.step(dof["t"], dof["dof"], where="post", color="tab:purple", lw=1.0, label="DoF")
    if math.isfinite(metrics.get("dof_set", math.nan)) and metrics.get("dof_set", 0) > 0:
        ax.axhline(metrics["dof_set"], color="tab:green", lw=0.8, ls="--", label=f"DoF_set {metrics['dof_set']:.2f}")
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("DoF [-]")
    ax.set_title("Degree of Fault")
    ax = axes[4]
    if dof is not None and "indicators.leak_lpm" in (dof.dtype.names or ()):
        ax.step(dof["t"], dof["indicators.leak_lpm"], where="post", color="tab:brown", lw=1.0,
                label="leak estimate")
    truth = _rows(data, "sim_truth")
    if truth is not None:
        t, q, k_l = _decimate(truth["t"], truth["leakage_flow"], truth["leakage_coeff"])
        dp_ref = metrics["leak_dp_ref_pa"]
        ax.plot(t, k_l * math.sqrt(dp_ref) * 6e4, color="tab:red", lw=1.0,
                label=f"true leak at {dp_ref / 1e6:g} MPa (simulator)")
        ax.plot(t, np.abs(q) * 6e4, color="tab:pink", lw=0.6, alpha=0.7, label="true leak flow |Q| now (simulator)")
    if threshold_lpm is not None:
        ax.axhline(threshold_lpm, color="black", lw=0.8, ls="--", label=f"threshold {threshold_lpm:g} L/min")
    ax.set_ylabel("leak [L/min]")
    ax.set_title("flow-balance leak estimate")
    ax.set_xlabel("sample time t [s]")
    for i, a in enumerate(axes):
        _events(a, metrics, label=(i == 0))
        a.grid(True, alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="upper left", fontsize=8, ncol=4)
    return fig


def _fmt(value: Any) -> str:
    if value is None:
        return "not recorded"
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.4g}"
    if isinstance(value, tuple):
        return " .. ".join(_fmt(v) for v in value)
    if isinstance(value, list):
        return "; ".join(f"{t:.3f} s: {why}" for t, why in value) or "none"
    return str(value)


_LABELS = {
    "profile": "profile", "modes": "controller modes", "run_s": "run [s]", "load_mass_kg": "load mass [kg]",
    "fault_onset_s": "fault onset [s]", "max_true_leak_lpm": "true leak flow, max |Q| [L/min]",
    "true_leak_at_dp_ref_lpm": "true leak at {dp_ref_mpa:g} MPa, max [L/min]",
    "rmse_m_s": "RMSE, whole run [m/s]", "rmse_before_fault_m_s": "RMSE before the fault [m/s]",
    "rmse_after_fault_m_s": "RMSE after the fault [m/s]", "max_abs_u_V": "max |u| [V]",
    "first_detection_t_s": "first detection [s]", "detection_delay_s": "detection delay [s]",
    "false_detections_before_fault": "detections before the fault", "latch_t_s": "latch time [s]",
    "dof_set": "DoF_set", "run_samples": "run samples",
    "late_commands": "late commands in the run (actuator counter late_commands)",
    "trips": "guard trips",
}


def table_rows(metrics: Mapping[str, Any], manifest: Manifest, threshold_lpm: float | None,
               source: str) -> list[tuple[str, str]]:
    """(label, value) rows: the metrics, then the run's settings and versions."""
    rows = [(label.format(dp_ref_mpa=metrics["leak_dp_ref_pa"] / 1e6), _fmt(metrics[key]))
            for key, label in _LABELS.items() if key in metrics]
    rows += [
        ("recording", source), ("rig", manifest.rig), ("recorded", f"{manifest.started} .. {manifest.ended or '?'}"),
        ("complete", "yes" if manifest.complete else "no (recorder did not close it)"),
        ("recorded with", f"eha-ftc {manifest.package_version or '?'}"), ("report by", f"eha-ftc {__version__}"),
        ("leak threshold [L/min]", _fmt(threshold_lpm) if threshold_lpm is not None else "-"),
    ]
    rows += [(f"stream {n}", f"{s.count} messages, {s.dropped} dropped ({s.schema_} v{s.version})")
             for n, s in manifest.streams.items()]
    return rows


def write_report(output: os.PathLike | str, data: Mapping[str, NDArray], manifest: Manifest, source: str,
                 threshold_lpm: float | None = None, fault_at: float | None = None,
                 dp_ref_pa: float | None = None) -> dict[str, Any]:
    """Write the report (``.html`` or ``.pdf`` by suffix); return the metrics (see :func:`run_metrics`)."""
    out = Path(output)
    metrics = run_metrics(data, fault_at, dp_ref_pa)
    fig = report_figure(data, metrics, threshold_lpm)
    rows = table_rows(metrics, manifest, threshold_lpm, source)
    title = f"eha-ftc run report: {Path(source).name} (rig {manifest.rig})"
    suffix = out.suffix.lower()
    if suffix == ".html":
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        png = base64.b64encode(buf.getvalue()).decode("ascii")
        cells = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
        out.write_text(
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>body{{font-family:sans-serif;margin:2em}}"
            "table{border-collapse:collapse}th,td{border:1px solid #bbb;padding:3px 8px;text-align:left}"
            "th{background:#f2f2f2;font-weight:normal}img{max-width:100%}</style></head><body>\n"
            f"<h1>{html.escape(title)}</h1>\n<img alt=\"run figures\" src=\"data:image/png;base64,{png}\">\n"
            f"<h2>Run</h2>\n<table>\n{cells}\n</table>\n</body></html>\n", encoding="utf-8")
    elif suffix == ".pdf":
        from matplotlib.backends.backend_pdf import PdfPages
        from matplotlib.figure import Figure

        with PdfPages(out, metadata={"Title": title, "Creator": f"eha-ftc {__version__}"}) as pdf:
            fig.suptitle(title)
            pdf.savefig(fig)
            page = Figure(figsize=(8.27, 11.69))
            ax = page.add_subplot()
            ax.axis("off")
            ax.set_title(title, fontsize=10)
            table = ax.table(cellText=[[k, v[:90]] for k, v in rows], colWidths=[0.35, 0.65], loc="upper center",
                             cellLoc="left")
            table.auto_set_font_size(False)
            table.set_fontsize(7)
            table.scale(1.0, 1.25)
            pdf.savefig(page)
    else:
        raise ValueError(f"report must be .html or .pdf, got {out.suffix!r}")
    return metrics
