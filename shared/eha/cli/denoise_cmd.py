"""``eha denoise``: offline wavelet denoising of CSV or .npy recordings.

The lead registers :func:`denoise` on the main Typer app. CSV files need a
header row; by default every numeric column except a time column (``t``,
``time``, ``time_s``, ``timestamp``, any case) is denoised, and all other
columns are written back unchanged. ``.npy`` arrays are ``(n,)`` or
``(n, channels)`` with time along axis 0; ``--column`` then takes indices.
The output has the input's format.
"""

from __future__ import annotations

import csv
import io
from enum import Enum
from pathlib import Path
from typing import Optional

from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    import numpy as np

    from eha.conditioning.denoise import DenoiseOptions

__all__ = ["denoise", "TIME_COLUMNS"]

#: Column names treated as time (never denoised unless asked for by name).
TIME_COLUMNS = frozenset({"t", "time", "time_s", "timestamp"})


class Method(str, Enum):
    fuzzy = "fuzzy"
    soft = "soft"
    hard = "hard"


class Rule(str, Enum):
    fixed = "fixed"
    universal = "universal"
    sure = "sure"


def _options(**fields) -> DenoiseOptions:
    from pydantic import ValidationError

    from eha.conditioning.denoise import DenoiseOptions

    try:
        return DenoiseOptions(**fields)
    except ValidationError as exc:
        msgs = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        raise typer.BadParameter(msgs) from None


def _run(data: np.ndarray, opts: DenoiseOptions) -> np.ndarray:
    from eha.conditioning.denoise import wavelet_denoise

    try:
        return wavelet_denoise(data, axis=0, **opts.model_dump())
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None


def _parse_float(text: str) -> float | None:
    """The cell's number; NaN for an empty cell (a gap); None for text that is not a number."""
    if not text.strip():
        return float("nan")
    try:
        return float(text)
    except ValueError:
        return None


def refuse_non_finite(src: Path, name: str, values, first_line: int | None = None) -> None:
    """Raise a BadParameter naming the first row of ``values`` that is NaN, infinite or empty.

    The wavelet transform spreads one missing value over every coefficient it
    touches (hundreds of rows), so a gap is an error, not something to denoise.
    """
    import numpy as np

    bad = np.flatnonzero(~np.isfinite(np.asarray(values, dtype=float)))
    if bad.size:
        where = f"line {bad[0] + first_line}" if first_line is not None else f"row {bad[0]}"
        more = f" (and {bad.size - 1} more)" if bad.size > 1 else ""
        raise typer.BadParameter(
            f"{src}: {where}, column {name}: not a finite number{more}; fill or drop the gap first "
            "(a wavelet transform would spread it over hundreds of rows)", param_hint="INPUT")


def _denoise_csv(src: Path, dst: Path, opts: DenoiseOptions, columns: list[str]) -> list[str]:
    import numpy as np

    try:
        with open(src, newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise typer.BadParameter(f"cannot read {src}: {exc}", param_hint="INPUT") from None
    if len(rows) < 2:
        raise typer.BadParameter(f"{src} needs a header row and data rows", param_hint="INPUT")
    header, body = rows[0], rows[1:]
    if any(len(r) != len(header) for r in body):
        raise typer.BadParameter(f"{src}: rows differ in length from the header", param_hint="INPUT")
    values = [[_parse_float(r[j]) for r in body] for j in range(len(header))]
    # A column is numeric when every cell is a number or empty; the chosen ones must then be finite.
    numeric = [j for j, col in enumerate(values)
               if all(v is not None for v in col) and any(v == v for v in col)]
    if columns:
        unknown = [c for c in columns if c not in header]
        if unknown:
            raise typer.BadParameter(f"no column {unknown} in {header}", param_hint="--column")
        chosen = [header.index(c) for c in columns]
        bad = [header[j] for j in chosen if j not in numeric]
        if bad:
            raise typer.BadParameter(f"column(s) {bad} are not numeric", param_hint="--column")
    else:
        chosen = [j for j in numeric if header[j].strip().lower() not in TIME_COLUMNS]
        if not chosen:
            raise typer.BadParameter(f"{src} has no numeric signal column", param_hint="INPUT")
    for j in chosen:
        refuse_non_finite(src, header[j], values[j], first_line=2)  # line 1 is the header
    data = np.array([values[j] for j in chosen], dtype=float).T
    den = _run(data, opts)
    for k, j in enumerate(chosen):
        for r, v in zip(body, den[:, k]):
            r[j] = repr(float(v))
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows([header] + body)
    dst.write_text(buf.getvalue())
    return [header[j] for j in chosen]


def _denoise_npy(src: Path, dst: Path, opts: DenoiseOptions, columns: list[str]) -> list[str]:
    import numpy as np

    try:
        arr = np.load(src, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise typer.BadParameter(f"cannot read {src}: {exc}", param_hint="INPUT") from None
    if arr.ndim not in (1, 2) or not np.issubdtype(arr.dtype, np.number):
        raise typer.BadParameter(
            f"{src}: need a numeric array of shape (n,) or (n, channels), got {arr.dtype} {arr.shape}",
            param_hint="INPUT",
        )
    out = arr.astype(float)
    if arr.ndim == 1:
        if columns:
            raise typer.BadParameter("a 1-D array has no columns", param_hint="--column")
        refuse_non_finite(src, "0", out)
        out = _run(out, opts)
        dst_names = ["0"]
    else:
        try:
            idx = [int(c) for c in columns] if columns else list(range(arr.shape[1]))
        except ValueError:
            raise typer.BadParameter("for .npy input --column takes indices", param_hint="--column") from None
        if any(not -arr.shape[1] <= i < arr.shape[1] for i in idx):
            raise typer.BadParameter(f"column index out of range 0..{arr.shape[1] - 1}", param_hint="--column")
        for i in idx:
            refuse_non_finite(src, str(i), out[:, i])
        out[:, idx] = _run(out[:, idx], opts)
        dst_names = [str(i) for i in idx]
    np.save(dst, out)
    return dst_names


_READERS = {".csv": _denoise_csv, ".npy": _denoise_npy}


def denoise(
    input: Path = typer.Argument(..., help="CSV (with header row) or .npy recording."),
    output: Path = typer.Option(..., "-o", "--output", help="Output file, same format as INPUT."),
    method: Method = typer.Option(Method.fuzzy, help="Thresholding function (eqs 22-27)."),
    wavelet: str = typer.Option("db4", help="PyWavelets discrete wavelet ('db2' is D4)."),
    level: int = typer.Option(5, min=1, help="Decomposition levels (clipped to the maximum)."),
    alpha: float = typer.Option(0.75, help="Fuzzy zero-rule width (x lambda), > 0."),
    beta: float = typer.Option(32.0, help="Fuzzy pass-rule slope (/ lambda), > 0."),
    column: Optional[list[str]] = typer.Option(
        None, "--column", "-c", help="Column to denoise (repeatable); CSV name or .npy index."
    ),
    threshold: Rule = typer.Option(Rule.fixed, help="Threshold rule: eq 20, universal, SURE."),
) -> None:
    """Denoise recorded signals with wavelet shrinkage (thesis ch. 3)."""
    suffix = input.suffix.lower()
    if suffix not in _READERS:
        raise typer.BadParameter(f"unsupported file type {input.suffix!r} (use .csv or .npy)", param_hint="INPUT")
    if not input.is_file():
        raise typer.BadParameter(f"{input} does not exist or is not a file", param_hint="INPUT")
    if output.suffix.lower() != suffix:
        raise typer.BadParameter(f"output must also be {suffix}", param_hint="-o")
    opts = _options(
        wavelet=wavelet, level=level, method=method.value, threshold=threshold.value,
        alpha=alpha, beta=beta,
    )
    try:
        done = _READERS[suffix](input, output, opts, list(column or []))
    except OSError as exc:  # reading errors are reported by the readers
        raise typer.BadParameter(f"cannot write {output}: {exc}", param_hint="-o") from None
    typer.echo(f"denoised {', '.join(done)} -> {output}")
