"""``eha report``: one self-contained HTML or PDF report of a recorded run (figures and table)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from eha.cli.common import fail


def report(
    recording: Path = typer.Argument(..., help="recording: CSV directory, .mcap or .npz"),
    output: Path = typer.Option(..., "-o", "--output", help="report file: .html (PNG embedded) or .pdf"),
    fault_at: Optional[float] = typer.Option(
        None, "--fault-at", help="fault onset, sample time [s] (default: from the simulator's truth stream)"),
    flow_calibration: Optional[Path] = typer.Option(
        None, "--flow-calibration", help="flow-balance calibration JSON for the threshold (default: packaged)"),
) -> None:
    """Tracking, pressures, command, DoF and leak estimate on one time axis, and the run's table."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        fail("eha report needs matplotlib: pip install 'eha-ftc[plots]'", code=2)
    from eha.detection.flow_balance import FlowBalanceModel, default_model
    from eha.recordings import load_any, manifest_of
    from eha.report import write_report

    if output.suffix.lower() not in (".html", ".pdf"):
        fail(f"report must be .html or .pdf, got {output.suffix!r}", code=2)
    try:
        model = (FlowBalanceModel.model_validate_json(flow_calibration.read_text()) if flow_calibration
                 else default_model())
        manifest = manifest_of(recording)
        data = load_any(recording)
    except (OSError, ValueError) as exc:
        fail(f"cannot read {recording}: {exc}", code=2)
    metrics = write_report(output, data, manifest, str(recording), model.threshold_lpm, fault_at,
                           model.settings.dp_ref)
    shown = ("rmse_before_fault_m_s", "rmse_after_fault_m_s", "detection_delay_s", "latch_t_s", "max_abs_u_V")
    typer.echo(", ".join(f"{k} {metrics[k]:.4g}" for k in shown if k in metrics) + f" -> {output}")
