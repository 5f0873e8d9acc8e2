"""The tuning result file: settings, MNM checkpoint and every evaluation.

One JSON document (:class:`TuningResult`) is both the result and the
checkpoint of a tuning: it holds the objective settings, the budget, the
:class:`eha.optim.mnm.MNMState` of the last checkpoint (so ``eha tune`` can
resume from it) and the list of evaluated points with their OF (for the
OF-versus-(mu, lam) plot of Fig 5.2).  :func:`runs_table` renders the
per-run table (Table 5.5 layout, parameters in :data:`PARAM_ORDER`) and
:func:`plot_of_mu_lam` the scatter plot.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from eha.control.gains import FOPIDParams, GainSet
from eha.optim.mnm import MNMState
from eha.tuning.objective import LOWER, PARAM_ORDER, UPPER, ObjectiveConfig, params_from_vector

__all__ = [
    "RESULT_KIND",
    "TuningResult",
    "load_result",
    "save_result",
    "best_params",
    "runs_table",
    "plot_of_mu_lam",
    "gain_set_from_result",
]

RESULT_KIND = "eha.tuning.result"


class TuningResult(BaseModel):
    """A tuning run, complete or resumable.

    Attributes
    ----------
    mode : {"offline", "online"}
        Simulation in-process, or experiments on a running controller.
    objective : ObjectiveConfig
        Case, target, profile and envelope of every evaluation.
    restarts, max_iter : int
        Budget R and N_max (Table 5.1).
    seed : int
        Seed of the MNM search.
    state : MNMState
        Checkpoint of the search (``state.phase == "done"`` when finished).
    stop_reason : str
        Rule that ended the search; empty while resumable.
    evaluations : list of list of float
        One row ``[Kp, Ki, Kd, mu, lam, OF]`` per evaluation, in order.
    elapsed_s : float
        Wall time spent so far over all sessions, s (as measured by the caller).
    """

    model_config = ConfigDict(extra="forbid")

    kind: Literal["eha.tuning.result"] = RESULT_KIND
    version: Literal[1] = 1
    mode: Literal["offline", "online"]
    objective: ObjectiveConfig
    param_order: tuple[str, ...] = PARAM_ORDER
    lower: tuple[float, ...] = LOWER
    upper: tuple[float, ...] = UPPER
    restarts: int = Field(ge=1)
    max_iter: int = Field(ge=1)
    seed: int = 0
    state: MNMState
    stop_reason: str = ""
    evaluations: list[list[float]] = Field(default_factory=list)
    elapsed_s: float = Field(0.0, ge=0.0)

    @property
    def done(self) -> bool:
        return bool(self.stop_reason)


def save_result(path: str | Path, result: TuningResult) -> None:
    """Write ``result`` atomically (a crash mid-write keeps the previous file)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(result.model_dump_json(), encoding="utf-8")
    os.replace(tmp, path)


def load_result(path: str | Path) -> TuningResult:
    """Read and validate a result file."""
    return TuningResult.model_validate_json(Path(path).read_text(encoding="utf-8"))


def best_params(result: TuningResult) -> tuple[FOPIDParams, float]:
    """Best evaluated parameter set and its OF (first of equals, in evaluation order).

    Taken from the evaluation log, which also holds the evaluations of a step
    interrupted by the budget (not yet in the checkpoint's ``x_best``).
    """
    if not result.evaluations:
        raise ValueError("the result holds no evaluation yet")
    ev = np.asarray(result.evaluations, dtype=float)
    i = int(np.argmin(ev[:, -1]))
    return params_from_vector(ev[i, :-1]), float(ev[i, -1])


def gain_set_from_result(result: TuningResult, name: str) -> GainSet:
    """A one-entry gain set ``{name: best parameters}`` with provenance."""
    params, of = best_params(result)
    o = result.objective
    return GainSet(sets={name: params}, meta={
        "source": f"MNM {result.mode} tuning", "case": o.case, "target": o.target,
        "profile": o.profile, "of": of, "evaluations": result.state.nfev,
    })


def runs_table(result: TuningResult) -> str:
    """Per-run table (Table 5.5 layout) with the best point, as plain text."""
    head = ("run", "Kp", "Ki", "Kd", "mu", "lam", "OF", "evals", "stop")
    rows = []
    for i, r in enumerate(result.state.runs, 1):
        rows.append((str(i), *(f"{v:.4g}" for v in r.x), f"{r.fun:.5g}",
                     str(r.nfev + r.nfev_projection), r.stop))
    if result.evaluations:
        p, of = best_params(result)
        rows.append(("best", *(f"{getattr(p, k):.4g}" for k in PARAM_ORDER), f"{of:.5g}",
                     str(len(result.evaluations)), result.stop_reason or "(resumable)"))
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    o = result.objective
    w = o.weights
    lines = [f"{result.mode} tuning, case {o.case} (w_E {w.w_e:g}, w_J {w.w_j:g}), target {o.target}, "
             f"profile {o.profile}, R {result.restarts}, N_max {result.max_iter}",
             "  ".join(h.rjust(wd) for h, wd in zip(head, widths))]
    lines += ["  ".join(c.rjust(wd) for c, wd in zip(r, widths)) for r in rows]
    return "\n".join(lines)


def plot_of_mu_lam(result: TuningResult, path: str | Path) -> Path:
    """Scatter of every evaluated (mu, lam) coloured by log10 OF (Fig 5.2); best point starred.

    Failed (penalised) runs, OF >= ``objective.limits.of_cap``, are drawn as
    grey crosses so that the colour scale shows only accepted runs.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ev = np.asarray(result.evaluations, dtype=float).reshape(-1, len(PARAM_ORDER) + 1)
    i_mu, i_lam = PARAM_ORDER.index("mu"), PARAM_ORDER.index("lam")
    ok = ev[:, -1] < result.objective.limits.of_cap
    fig, ax = plt.subplots(figsize=(6.0, 4.8))
    if (~ok).any():
        ax.scatter(ev[~ok, i_mu], ev[~ok, i_lam], c="0.7", marker="x", s=12, label="failed run")
    if ok.any():
        sc = ax.scatter(ev[ok, i_mu], ev[ok, i_lam], c=np.log10(ev[ok, -1]), s=10, cmap="viridis")
        fig.colorbar(sc, ax=ax, label="log10 OF")
        b = int(np.argmin(ev[:, -1]))
        ax.scatter([ev[b, i_mu]], [ev[b, i_lam]], marker="*", s=180, c="red", edgecolors="k",
                   label=f"best OF {ev[b, -1]:.4g}")
    ax.set_xlabel("mu (derivative exponent)")
    ax.set_ylabel("lam (integral exponent)")
    ax.set_xlim(result.lower[i_mu], result.upper[i_mu])
    ax.set_ylim(result.lower[i_lam], result.upper[i_lam])
    o = result.objective
    ax.set_title(f"OF over (mu, lam): case {o.case}, {o.target}, {len(ev)} evaluations")
    if len(ev):
        ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
