"""``eha analyze``: fractal trajectories, wavelet statistics and DoF of a recording.

Input: a CSV with a header row, a ``.npy`` array (time along axis 0), or a
recording (CSV directory, ``.mcap`` or ``.npz``, :mod:`eha.recordings`), of
which the stream ``sensor_raw`` is read (``sensor_denoised`` if there is no raw one).
The analysed signal is either a column taken as it is (``--column``), or,
without ``--column``, the calibration's own monitored signal conditioned
from the file's ``p_a`` / ``p_b`` (Pa) or ``x`` (m) column exactly as the
calibration and the detector do (``eha.detection.signals``).  The sample
rate comes from ``--rate``, else from a time column (``t``, ``time``,
``time_s``, ``timestamp``), else 1 kHz.

Outputs in OUTDIR:

* ``fractal.csv``: time (end of each frame), vfd, lfd, stationary flag
  (wavelet-spectrum test, 5 %), one row per frame;
* ``wavelet_stats.csv``: level, time, mean, var, amax, acf1 of the detail
  coefficients of levels 1..J over non-overlapping 128-coefficient windows;
* ``dof.csv``: the DoF, its components, the nine indicators, ready and
  detected at every fractal point (batch equivalent of the detector);
* ``fractal.png``, ``wavelet.png``, ``dof.png``: plots in the style of
  the thesis's Figs 4.10 (signal and fractal trajectories), 4.17 (detail
  coefficients per level) and 4.28 (DoF against time).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Optional

from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    import numpy as np

    from eha.detection.dof import DegreeOfFault

__all__ = ["analyze", "read_recording", "load_calibration", "default_calibration_path"]

TIME_COLUMNS = ("t", "time", "time_s", "timestamp")


def default_calibration_path():
    """The packaged calibration of the simulated rig."""
    from importlib.resources import files

    return files("eha.detection").joinpath("data/sim_rig_calibration.json")


def load_calibration(path=None) -> DegreeOfFault:
    """Read a calibration JSON (default: the packaged simulated-rig one)."""
    from eha.detection.dof import DegreeOfFault

    src = default_calibration_path() if path is None else Path(path)
    try:
        return DegreeOfFault.model_validate_json(src.read_text())
    except (OSError, ValueError) as exc:
        raise typer.BadParameter(f"cannot load calibration {src}: {exc}", param_hint="--calibration") from None


RECORDING_STREAMS = ("sensor_raw", "sensor_denoised")


def _recording_columns(path: Path) -> dict[str, np.ndarray]:
    """Numeric columns of a recording's sensor stream (``t``, ``p_a``, ``p_b``, ``x``, ...)."""
    from eha.recordings import load_any, manifest_of

    try:
        recorded = manifest_of(path).streams
        stream = next((s for s in RECORDING_STREAMS if recorded.get(s) and recorded[s].count), None)
        if stream is None:
            raise ValueError(f"no samples on {' or '.join(RECORDING_STREAMS)} (recorded: {', '.join(recorded)})")
        table = load_any(path, [stream])[stream]
    except (OSError, KeyError, ValueError) as exc:
        raise typer.BadParameter(f"cannot read {path}: {exc}", param_hint="INPUT") from None
    return {name: table[name].astype(float) for name in table.dtype.names if table.dtype[name].kind in "fiub"}


def read_recording(path: Path) -> dict[str, np.ndarray]:
    """Columns of a CSV (by header name) or ``.npy`` file (by index as text), or of a recording's sensor stream.

    Raises
    ------
    typer.BadParameter
        Unsupported, unreadable or non-numeric input.
    """
    import numpy as np

    suffix = path.suffix.lower()
    if path.is_dir() or suffix in (".mcap", ".npz"):
        return _recording_columns(path)
    if not path.is_file():
        raise typer.BadParameter(f"{path} does not exist or is not a file", param_hint="INPUT")
    try:
        if suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
            if arr.ndim not in (1, 2) or not np.issubdtype(arr.dtype, np.number):
                raise ValueError(f"need a numeric (n,) or (n, channels) array, got {arr.dtype} {arr.shape}")
            arr = arr.reshape(arr.shape[0], -1).astype(float)
            return {str(j): arr[:, j] for j in range(arr.shape[1])}
        if suffix == ".csv":
            with open(path, newline="") as fh:
                rows = list(csv.reader(fh))
            if len(rows) < 2:
                raise ValueError("needs a header row and data rows")
            header = [h.strip() for h in rows[0]]
            body = rows[1:]
            for line, row in enumerate(body, start=2):
                if len(row) != len(header):
                    raise ValueError(f"line {line} has {len(row)} cells, the header {len(header)}")
            # Empty cells read as NaN here: the analysed column is then refused naming the line.
            data = np.array([[c if c.strip() else "nan" for c in row] for row in body], dtype=float)
            return {h: data[:, j] for j, h in enumerate(header)}
    except (OSError, ValueError, UnicodeDecodeError, csv.Error) as exc:
        raise typer.BadParameter(f"cannot read {path}: {exc}", param_hint="INPUT") from None
    raise typer.BadParameter(f"unsupported file type {path.suffix!r} (use .csv or .npy)", param_hint="INPUT")


def sample_rate(cols: dict[str, np.ndarray], rate: float | None) -> float:
    """``rate``, else the median step of a time column, else 1 kHz."""
    import numpy as np

    if rate is not None:
        return float(rate)
    for name, v in cols.items():
        if name.lower() in TIME_COLUMNS and v.size > 1:
            step = float(np.median(np.diff(v)))
            if step > 0:
                return 1.0 / step
    return 1000.0


def analysed_signal(cols, column, model, dt, src: Path, notes: list[str]):
    """The signal to analyse and a label for it; a NaN, infinite or empty cell is refused naming its row.
    What the user should know about the choice is appended to ``notes``."""
    from eha.cli.denoise_cmd import refuse_non_finite
    from eha.detection.signals import SIGNALS, monitored_signal

    first_line = 2 if src.suffix.lower() == ".csv" else None
    if column is None and len(cols) == 1:
        column = next(iter(cols))  # a 1-D array (or one column): analysed as it is
        notes.append(f"{src}: one column, analysed as it is (a p_b/p_a/x column would be conditioned first)")
    if column is not None:
        if column not in cols:
            raise typer.BadParameter(f"no column {column!r} in {sorted(cols)}", param_hint="--column")
        refuse_non_finite(src, column, cols[column], first_line)
        return cols[column], column
    need = SIGNALS[model.signal][0]
    if need not in cols:
        raise typer.BadParameter(
            f"the calibration monitors {model.signal!r}, which needs a {need!r} column; "
            f"columns are {sorted(cols)} (or choose one with --column)", param_hint="INPUT")
    refuse_non_finite(src, need, cols[need], first_line)
    return monitored_signal(model.signal, dt, **{need: cols[need]}), f"{model.signal} (conditioned)"


def _write_csv(path: Path, header, columns):
    import numpy as np

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows(zip(*[np.asarray(c).tolist() for c in columns]))


#: Unit of the conditioned monitored signals (eha.detection.signals).
SIGNAL_UNITS = {"p_b": "MPa", "p_a": "MPa", "jerk": "m/s^3"}


def calibration_rate(model, packaged: bool) -> float | None:
    """The sample rate a calibration was made at: 1 kHz for the packaged (simulated-rig) one, else the
    ``sampled at N Hz`` that ``eha calibrate`` writes into its source; None if it does not say."""
    import re

    if packaged:
        return 1000.0
    found = re.search(r"sampled at ([0-9.eE+]+) Hz", model.source)
    return float(found.group(1)) if found else None


def _dof_note(tr) -> str:
    """Why the DoF is 0 where it is: not ready yet, or which of the three factors of eq. 41 is 0."""
    import numpy as np

    names = ("DoF_sigma", "DoF_l", "DoF_4")
    if not tr.ready.any():
        return "DoF 0 throughout: the indicator windows never filled (recording too short)"
    zero = [n for k, n in enumerate(names) if np.all(tr.components[tr.ready, k] == 0.0)]
    if np.all(tr.dof[tr.ready] == 0.0) and zero:
        return f"DoF = C_DoF x DoF_sigma x DoF_l x DoF_4 (eq. 41) is 0 because {' and '.join(zero)} = 0 throughout"
    return "DoF = C_DoF x DoF_sigma x DoF_l x DoF_4 (eq. 41): 0 wherever any factor is 0 (or before ready)"


def _plots(out, t, x, label, unit, fr_t, vfd, lfd, details, dt, wavelet, tr, name):
    try:
        import matplotlib
    except ImportError:
        raise typer.BadParameter(
            "plots need matplotlib: pip install 'eha-ftc[plots]' (or pass --no-plots)") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from eha.detection.wavelet_stats import coefficient_sample_index

    # Fig 4.10 style: the signal above its two fractal trajectories.
    t0 = t[0]
    fig, ax = plt.subplots(2, 1, sharex=True, figsize=(9, 6))
    ax[0].set_title(f"{name}: {label} and its fractal trajectories (frames end at the points)")
    ax[0].plot(t, x, lw=0.5)
    ax[0].set_ylabel(f"{label} [{unit}]")
    ax[1].plot(fr_t, vfd, label="variance FD")
    ax[1].plot(fr_t, lfd, label="length FD")
    ax[1].set_xlabel("time [s]")
    ax[1].set_ylabel("fractal dimension")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(out / "fractal.png", dpi=110)
    plt.close(fig)
    # Fig 4.17 style: detail coefficients of every level against time.
    fig, ax = plt.subplots(len(details), 1, sharex=True, figsize=(9, 1.6 * len(details) + 1))
    np.atleast_1d(ax)[0].set_title(f"{name}: {wavelet} detail coefficients of {label}, levels 1-{len(details)}")
    for j, (a, d) in enumerate(zip(np.atleast_1d(ax), details), start=1):
        a.plot(t0 + coefficient_sample_index(np.arange(d.size), j, wavelet) * dt, d, lw=0.5)
        a.set_ylabel(f"d{j} [{unit}]")
    np.atleast_1d(ax)[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(out / "wavelet.png", dpi=110)
    plt.close(fig)
    # Fig 4.28 style: DoF and its components.
    fig, ax = plt.subplots(2, 1, sharex=True, figsize=(9, 6))
    ax[0].set_title(f"{name}: Degree of Fault\n{_dof_note(tr)}", fontsize=9)
    ax[0].plot(tr.t, tr.dof, color="k")
    ax[0].set_ylabel("DoF [-]")
    for k, name in enumerate(("DoF_sigma", "DoF_l", "DoF_4")):
        ax[1].plot(tr.t, tr.components[:, k], label=name)
    ax[1].set_ylabel("factor [-]")
    ax[1].set_xlabel("time [s]")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(out / "dof.png", dpi=110)
    plt.close(fig)


def analyze(
    input: Path = typer.Argument(..., help="CSV (header row) or .npy recording."),
    outdir: Path = typer.Option(..., "-o", "--output", help="Output directory (created)."),
    rate: Optional[float] = typer.Option(None, "--rate", min=0.001, help="Sample rate, Hz."),
    frame: int = typer.Option(1024, "--frame", min=16, help="Fractal frame length, samples."),
    overlap: int = typer.Option(512, "--overlap", min=0, help="Overlap of consecutive frames, samples."),
    column: Optional[str] = typer.Option(None, "--column", "-c", help="Column analysed as it is."),
    calibration: Optional[Path] = typer.Option(None, "--calibration", help="DoF calibration JSON."),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="Write the PNG plots."),
) -> None:
    """Fractal dimensions, wavelet statistics and Degree of Fault of a recording (thesis ch. 4)."""
    import sys

    import numpy as np

    from eha.detection.dof import INDICATOR_NAMES, degree_of_fault_trajectory
    from eha.detection.fractal import fractal_trajectories
    from eha.detection.stationarity import stationarity_flags
    from eha.detection.wavelet_stats import coefficient_sample_index, detail_coefficients, moving_statistics

    if overlap >= frame:
        raise typer.BadParameter("overlap must be smaller than the frame", param_hint="--overlap")
    if 4 * 16 > frame:
        raise typer.BadParameter("the frame needs at least 64 samples (lags up to 16)", param_hint="--frame")
    # Progress on stderr, one step per stage. The analysis is a few vectorised calls (under a tenth of the
    # time on a long CSV, by cProfile); reading, conditioning and the plots take the rest, and none of them
    # splits exactly into chunks, so stages are what can be reported honestly. Always on: click draws the
    # bar only on a terminal (elsewhere it writes the label once), and a short file's stages pass in well
    # under a second. Notes wait until the bar has ended its line.
    stages = ["reading", "conditioning", "fractal, wavelet and DoF analysis", *(["plots"] if plots else [])]
    notes: list[str] = []
    try:
        with typer.progressbar(length=len(stages), label=f"analyze {input.name}", file=sys.stderr,
                               show_eta=True, show_pos=True, item_show_func=lambda stage: stage) as bar:
            bar.current_item = stages[0]  # typer's bar takes the item shown as an attribute
            bar.render_progress()

            def next_stage() -> None:
                bar.current_item = stages[min(bar.pos + 1, len(stages) - 1)]
                bar.update(1)

            cols = read_recording(input)
            model = load_calibration(calibration)
            hz = sample_rate(cols, rate)
            dt = 1.0 / hz
            next_stage()
            x, label = analysed_signal(cols, column, model, dt, input, notes)
            cal_hz = calibration_rate(model, packaged=calibration is None)
            if cal_hz is not None and abs(hz - cal_hz) > 1e-6 * cal_hz:
                notes.append(typer.style(
                    f"warning: {input.name} is sampled at {hz:g} Hz, the calibration at {cal_hz:g} Hz: its "
                    f"thresholds belong to that rate; the DoF is not comparable (calibrate at {hz:g} Hz)",
                    fg=typer.colors.YELLOW))
            if x.size < frame:
                raise typer.BadParameter(f"{input} has {x.size} samples, fewer than one frame ({frame})")
            if not np.all(np.isfinite(x)):
                raise typer.BadParameter(f"{input}: the analysed signal has non-finite values", param_hint="INPUT")
            hop = frame - overlap
            # The recording's own clock: times start where its time column starts (0 without one).
            t0 = next((float(v[0]) for n, v in cols.items() if n.lower() in TIME_COLUMNS and v.size), 0.0)
            t = t0 + np.arange(x.size) * dt
            next_stage()
            starts, vfd, lfd = fractal_trajectories(x, frame, hop, model.fd_max_lag)
            flags, _ = stationarity_flags(x, frame, hop)
            fr_t = t0 + (starts + frame - 1) * dt
            outdir.mkdir(parents=True, exist_ok=True)
            _write_csv(outdir / "fractal.csv", ["time", "vfd", "lfd", "stationary"],
                       [fr_t, vfd, lfd, np.asarray(flags, dtype=int)])
            details = detail_coefficients(x, model.wavelet, model.level)
            rows = [[], [], [], [], [], []]
            for j, d in enumerate(details, start=1):
                if d.size < 128:
                    continue
                ms = moving_statistics(d, 128, 128)
                for col, v in zip(rows, (np.full(ms.end.size, j),
                                         t0 + coefficient_sample_index(ms.end, j, model.wavelet) * dt,
                                         ms.mean, ms.var, ms.amax, ms.acf1)):
                    col.extend(np.asarray(v).tolist())
            _write_csv(outdir / "wavelet_stats.csv", ["level", "time", "mean", "var", "amax", "acf1"], rows)
            # The DoF uses the calibration's own frame settings: its thresholds belong to them.
            tr = degree_of_fault_trajectory(x, dt, model, t0=t0)
            detected = tr.ready & (tr.dof > model.detection_threshold)
            _write_csv(outdir / "dof.csv",
                       ["time", "dof", "dof_sigma", "dof_l", "dof_4", *INDICATOR_NAMES, "ready", "detected"],
                       [tr.t, tr.dof, *tr.components.T, *tr.indicators.T, tr.ready.astype(int),
                        detected.astype(int)])
            if plots:
                next_stage()
                unit = (SIGNAL_UNITS.get(model.signal, "?") if label.endswith("(conditioned)")
                        else f"units of {label}")
                _plots(outdir, t, x, label, unit, fr_t, vfd, lfd, details, dt, model.wavelet, tr, input.name)
            bar.current_item = None  # done: no stage under way
            bar.update(1)
    finally:
        for note in notes:
            typer.echo(note, err=True)
    typer.echo(f"{label}: {x.size} samples at {hz:g} Hz, {starts.size} frames, "
               f"{int(detected.sum())} of {int(tr.ready.sum())} ready points detected -> {outdir}")
