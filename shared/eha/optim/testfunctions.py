"""Bounded test functions with known global minima for the optimisers.

Each function takes ``x`` of shape ``(..., n)`` and returns an array of shape
``(...)`` (a 0-d array for a single point), so the same code serves scalar
objectives and vectorised checks. They are module-level functions so they can
be pickled to worker processes.

:data:`PROBLEMS` maps a name to a :class:`TestProblem` holding the standard
search box and the known global minimum value.

References
----------
.. [1] S. Surjanovic and D. Bingham, "Virtual Library of Simulation
   Experiments: Test Functions and Datasets", Simon Fraser University,
   https://www.sfu.ca/~ssurjano/optimization.html (definitions, boxes and
   minima used below).
.. [2] M. Jamil and X.-S. Yang, "A literature survey of benchmark functions
   for global optimization problems", Int. J. Math. Model. Numer. Optim. 4(2),
   2013.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = [
    "TestProblem",
    "PROBLEMS",
    "sphere",
    "rosenbrock",
    "rastrigin",
    "griewank",
    "shubert",
    "branin",
    "hartmann6",
    "trid",
]


def sphere(x):
    """Sphere function, :math:`\\sum_i x_i^2`; minimum 0 at the origin."""
    x = np.asarray(x, dtype=float)
    return np.sum(x * x, axis=-1)


def rosenbrock(x):
    """Rosenbrock valley, :math:`\\sum_i 100(x_{i+1}-x_i^2)^2 + (1-x_i)^2`.

    Minimum 0 at ``x = (1, ..., 1)``; standard box ``[-5, 10]^n`` [1]_.
    """
    x = np.asarray(x, dtype=float)
    a, b = x[..., :-1], x[..., 1:]
    return np.sum(100.0 * (b - a * a) ** 2 + (1.0 - a) ** 2, axis=-1)


def rastrigin(x):
    """Rastrigin function, :math:`10n + \\sum_i x_i^2 - 10\\cos(2\\pi x_i)`.

    About :math:`11^n` local minima in the box ``[-5.12, 5.12]^n``; global
    minimum 0 at the origin [1]_.
    """
    x = np.asarray(x, dtype=float)
    return 10.0 * x.shape[-1] + np.sum(x * x - 10.0 * np.cos(2.0 * np.pi * x), axis=-1)


def griewank(x):
    """Griewank function, :math:`1 + \\sum_i x_i^2/4000 - \\prod_i \\cos(x_i/\\sqrt{i})`.

    Box ``[-600, 600]^n``; global minimum 0 at the origin [1]_.
    """
    x = np.asarray(x, dtype=float)
    i = np.arange(1, x.shape[-1] + 1)
    return 1.0 + np.sum(x * x, axis=-1) / 4000.0 - np.prod(np.cos(x / np.sqrt(i)), axis=-1)


_SHUBERT_I = np.arange(1, 6, dtype=float)


def shubert(x):
    """Shubert function (2-D), product of :math:`\\sum_{i=1}^5 i\\cos((i+1)x_j + i)`.

    Box ``[-10, 10]^2``: 760 local minima, 18 of them global with
    :math:`f^* = -186.7309` [1]_.
    """
    x = np.asarray(x, dtype=float)
    s = np.sum(_SHUBERT_I * np.cos((_SHUBERT_I + 1.0) * x[..., :, None] + _SHUBERT_I), axis=-1)
    return s[..., 0] * s[..., 1]


def branin(x):
    """Branin-Hoo function (2-D).

    Box ``x1 in [-5, 10], x2 in [0, 15]``; three global minima with
    :math:`f^* = 5/(4\\pi)`, about 0.397887 [1]_.
    """
    x = np.asarray(x, dtype=float)
    x1, x2 = x[..., 0], x[..., 1]
    b = 5.1 / (4.0 * np.pi**2)
    c = 5.0 / np.pi
    t = 1.0 / (8.0 * np.pi)
    return (x2 - b * x1 * x1 + c * x1 - 6.0) ** 2 + 10.0 * (1.0 - t) * np.cos(x1) + 10.0


_H6_ALPHA = np.array([1.0, 1.2, 3.0, 3.2])
_H6_A = np.array(
    [
        [10.0, 3.0, 17.0, 3.5, 1.7, 8.0],
        [0.05, 10.0, 17.0, 0.1, 8.0, 14.0],
        [3.0, 3.5, 1.7, 10.0, 17.0, 8.0],
        [17.0, 8.0, 0.05, 10.0, 0.1, 14.0],
    ]
)
_H6_P = 1e-4 * np.array(
    [
        [1312.0, 1696.0, 5569.0, 124.0, 8283.0, 5886.0],
        [2329.0, 4135.0, 8307.0, 3736.0, 1004.0, 9991.0],
        [2348.0, 1451.0, 3522.0, 2883.0, 3047.0, 6650.0],
        [4047.0, 8828.0, 8732.0, 5743.0, 1091.0, 381.0],
    ]
)


def hartmann6(x):
    """Hartmann 6-D function, :math:`-\\sum_i \\alpha_i \\exp(-\\sum_j A_{ij}(x_j-P_{ij})^2)`.

    Box ``[0, 1]^6``; six local minima, global :math:`f^* = -3.32237` at
    (0.20169, 0.150011, 0.476874, 0.275332, 0.311652, 0.6573) [1]_.
    """
    x = np.asarray(x, dtype=float)
    d = x[..., None, :] - _H6_P
    return -np.sum(_H6_ALPHA * np.exp(-np.sum(_H6_A * d * d, axis=-1)), axis=-1)


def trid(x):
    """Trid function, :math:`\\sum_i (x_i-1)^2 - \\sum_{i\\ge2} x_i x_{i-1}`.

    Convex (unimodal) in ``[-n^2, n^2]^n``; minimum :math:`-n(n+4)(n-1)/6` at
    :math:`x_i = i(n+1-i)` [1]_.
    """
    x = np.asarray(x, dtype=float)
    return np.sum((x - 1.0) ** 2, axis=-1) - np.sum(x[..., 1:] * x[..., :-1], axis=-1)


@dataclass(frozen=True)
class TestProblem:
    """A bounded test problem with a known global minimum.

    Attributes
    ----------
    name : str
        Short label used by the benchmark table.
    fun : callable
        Objective ``fun(x) -> float``; picklable.
    lower, upper : tuple of float
        The standard search box.
    f_min : float
        Known global minimum value.
    """

    __test__ = False  # not a pytest test class despite the name

    name: str
    fun: Callable
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    f_min: float

    @property
    def bounds(self) -> np.ndarray:
        """Box as an ``(n, 2)`` array of ``[lower, upper]`` rows."""
        return np.column_stack([self.lower, self.upper])

    @property
    def n(self) -> int:
        """Number of variables."""
        return len(self.lower)


def _box(lo: float, hi: float, n: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    return (lo,) * n, (hi,) * n


def _problem(name, fun, lo, hi, f_min):
    return TestProblem(name, fun, tuple(map(float, lo)), tuple(map(float, hi)), float(f_min))


PROBLEMS: dict[str, TestProblem] = {
    p.name: p
    for p in (
        _problem("rastrigin2", rastrigin, *_box(-5.12, 5.12, 2), 0.0),
        _problem("rastrigin5", rastrigin, *_box(-5.12, 5.12, 5), 0.0),
        # Same function, box moved so the optimum is not at the box centre
        # (the standard box favours centre-symmetric restart schemes).
        _problem("rastrigin2_offset", rastrigin, *_box(-2.62, 7.62, 2), 0.0),
        _problem("griewank2", griewank, *_box(-600.0, 600.0, 2), 0.0),
        _problem("griewank5", griewank, *_box(-600.0, 600.0, 5), 0.0),
        _problem("shubert", shubert, *_box(-10.0, 10.0, 2), -186.7309088310239),
        _problem("branin", branin, (-5.0, 0.0), (10.0, 15.0), 5.0 / (4.0 * np.pi)),
        _problem("hartmann6", hartmann6, *_box(0.0, 1.0, 6), -3.322368011415515),
        _problem("trid6", trid, *_box(-36.0, 36.0, 6), -50.0),
        _problem("rosenbrock2", rosenbrock, *_box(-5.0, 10.0, 2), 0.0),
        _problem("rosenbrock5", rosenbrock, *_box(-5.0, 10.0, 5), 0.0),
    )
}
"""Named test problems (standard boxes and known minima, see [1]_)."""
