"""The tension QP of the paper, with warm solvers for the control loop.

Every cycle the coordinator solves::

    minimise   sum_k W_k (Wdes_k - (J T)_k)^2  +  W_T sum_j T_j^2
    subject to Tmin_j <= T_j <= Tmax_j

for the k controlled rows of the structure matrix ``J`` (k x n). In standard form this is
``1/2 T' P T + q' T`` with ``P = J' W J + W_T I`` and ``q = -J' W Wdes`` (half the cost: the
same minimiser, and one multiplication fewer each cycle); ``P`` is positive definite whatever
the geometry (``W_T > 0``), so fewer cables than degrees of freedom, parallel cables or an
unreachable wrench still have one best-effort answer. Where every wrench weight is the same
``c``, the solver poses ``P = J'J + (W_T / c) I`` and ``q = -J' Wdes`` (the same minimiser
again, without a weighting at all).

Backends, chosen by name: ``daqp`` (exact dual active-set, the default: fastest here, see the
README's benchmark), ``osqp`` (operator splitting, the design card's), ``scipy`` (bounded least
squares on the stacked form, a slow exact reference). A :class:`TensionSolver` keeps its
backend's workspace, its arrays and its exact step's DAQP models across cycles and rebuilds
them only when the set of modules changes (issue 33: the call costs little more than DAQP's).
"""

from __future__ import annotations

import math
import time
from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np

from coordinator.qp_backends import (
    BACKENDS,
    QP_BACKENDS,
    Backend,
    ExactStep,
    projected_gradient,
)

__all__ = ["BACKENDS", "DEFAULT_BACKEND", "QP_BACKENDS", "Bounds", "QPInputError",
           "TensionResult", "TensionSolver", "solve_tensions"]

_sum = np.add.reduce
DEFAULT_BACKEND = "daqp"


class QPInputError(ValueError):
    """Input the QP cannot be posed from: names the argument and what is wrong."""


@dataclass(slots=True)  # not frozen: a frozen dataclass costs 1.3 us more to make, per cycle
class TensionResult:
    """One solve: ``tensions`` (n), achieved ``wrench = J @ tensions`` and ``residual =
    w_des - wrench`` (k), ``feasible`` (exactly when every residual row of the tensions
    returned is within ``abs + rel |w_des|``), the backend's ``status`` (``solved``,
    ``inaccurate``, or ``fallback: why``; with ``; exact`` or ``; within`` when the exact
    step replaced the paper's answer), the wall time of the solve in microseconds (the exact
    step included), and the weights that give the paper's cost, :attr:`objective`. Read-only
    by convention (``dataclasses.replace`` makes a changed one)."""

    tensions: np.ndarray
    wrench: np.ndarray
    residual: np.ndarray
    feasible: bool
    status: str
    solve_us: float
    wrench_weights: np.ndarray
    tension_weight: float

    @property
    def objective(self) -> float:
        """The paper's cost at ``tensions``."""
        r, t = self.residual, self.tensions
        return float(np.dot(self.wrench_weights * r, r) + self.tension_weight * np.dot(t, t))


def _as_bounds(name: str, value: float | Sequence[float] | np.ndarray, n: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        array = np.full(n, float(array))
    if array.shape != (n,):
        raise QPInputError(f"{name} must be a scalar or have {n} entries, got shape {array.shape}")
    return array


class Bounds:
    """The tension bounds of ``n`` cables, checked once where they are made (finite,
    ``0 <= t_min <= t_max``; QPInputError naming what is wrong), so that a solve with them
    checks nothing more. ``lo`` and ``hi`` are its own copies, not to be written (DAQP takes
    them as writable buffers, so numpy's read-only flag cannot say so)."""

    __slots__ = ("hi", "lo")

    def __init__(self, t_min: float | Sequence[float] | np.ndarray,
                 t_max: float | Sequence[float] | np.ndarray, n: int) -> None:
        lo = _as_bounds("t_min", t_min, n)
        hi = _as_bounds("t_max", t_max, n)
        # in Python floats (cheaper than numpy's reductions at these sizes): the sums are
        # finite only without NaN or inf (or bounds so large that they overflow: the precise
        # checks then find nothing wrong), and then the least margins are exact
        low, high = lo.tolist(), hi.tolist()
        if not (math.isfinite(sum(low) + sum(high)) and min(low) >= 0.0
                and min((hi - lo).tolist()) >= 0.0):
            for name, bound in (("t_min", lo), ("t_max", hi)):
                if not np.all(np.isfinite(bound)):
                    raise QPInputError(f"{name} must be finite, got {bound}")
            if float(lo.min()) < 0.0:
                raise QPInputError(f"t_min must be >= 0 (cables cannot push), got {lo}")
            crossed = np.flatnonzero(lo > hi)
            if crossed.size:
                j = int(crossed[0])
                raise QPInputError(f"t_min > t_max for cable {j}: {lo[j]} > {hi[j]}")
        self.lo, self.hi = lo.copy() if lo is t_min else lo, hi.copy() if hi is t_max else hi


class TensionSolver:
    """A warm tension-QP solver for the control loop.

    ``solve`` validates its input (QPInputError), then never raises: a backend failure falls
    back to a bounded projected-gradient solve and says so in ``status``. When the paper's
    cost leaves a residual out of tolerance (it trades a little wrench for smaller tensions,
    which at the edge of the workspace can be a lot) and ``exact`` is on, the exact step
    (:meth:`_exact`) returns the least tensions that make the wrench, if any exist: the
    tensions returned and ``feasible`` always agree. The workspace (the backend's, ``P`` and
    ``q`` formed in place, the exact step's models) is kept across calls and rebuilt only when
    ``members`` (or the problem's size) changes; ``setups`` counts the rebuilds. ``bench qp``
    measures the call beside the bare DAQP solve.
    """

    def __init__(self, backend: str = DEFAULT_BACKEND,
                 wrench_weights: Sequence[float] | np.ndarray | None = None,
                 tension_weight: float = 1e-3, residual_abs: float = 2.0,
                 residual_rel: float = 0.02, exact: bool = True) -> None:
        try:
            self._factory = QP_BACKENDS.get(backend)
        except ValueError as exc:
            raise QPInputError(str(exc)) from None
        if not (math.isfinite(tension_weight) and tension_weight > 0.0):
            raise QPInputError(f"tension_weight must be finite and > 0, got {tension_weight}")
        if not (residual_abs >= 0.0 and residual_rel >= 0.0):
            raise QPInputError("residual tolerances must be >= 0")
        self.backend = backend
        self._weights = None if wrench_weights is None else np.asarray(wrench_weights, float)
        if self._weights is not None and (
                self._weights.ndim != 1 or not np.all(np.isfinite(self._weights))
                or np.any(self._weights <= 0.0)):
            raise QPInputError(f"wrench_weights must be finite and > 0, got {self._weights}")
        self.tension_weight = float(tension_weight)
        self.residual_abs = float(residual_abs)
        self.residual_rel = float(residual_rel)
        self._impl: Backend | None = None
        self._key: Hashable = None
        self._last: np.ndarray | None = None
        self._exact_step = exact
        self._work: _Workspace | None = None
        self.setups = 0

    def feasible(self, J: np.ndarray, w_des: np.ndarray, tensions: np.ndarray) -> bool:
        """Whether ``tensions`` make ``w_des`` on ``J``'s rows within the tolerances."""
        return self._within(w_des - J @ tensions, w_des)

    def reset(self) -> None:
        """Drop the workspace: the next solve sets the backend up anew."""
        self._impl, self._key, self._last = None, None, None

    def solve(self, J: np.ndarray, w_des: Sequence[float] | np.ndarray,
              t_min: float | Sequence[float] | np.ndarray,
              t_max: float | Sequence[float] | np.ndarray,
              members: Hashable = None) -> TensionResult:
        """Solve for the tensions of the k x n structure matrix ``J`` (controlled rows only)
        within ``t_min``..``t_max`` (scalars or one per cable): :meth:`solve_within` with
        them as :class:`Bounds`."""
        J, w_des = self._validated(J, w_des)
        return self.solve_within(J, w_des, Bounds(t_min, t_max, J.shape[1]), members)

    def solve_within(self, J: np.ndarray, w_des: Sequence[float] | np.ndarray,
                     bounds: Bounds, members: Hashable = None) -> TensionResult:
        """Solve for the tensions of the k x n structure matrix ``J`` within ``bounds`` (made
        where they change: the control loop's hot path checks only the shapes)."""
        J, w_des = self._validated(J, w_des)
        lo, hi = bounds.lo, bounds.hi
        if lo.shape[0] != J.shape[1]:
            raise QPInputError(f"bounds for {lo.shape[0]} cables, J has {J.shape[1]}")
        k, n = J.shape
        work = self._work
        if work is None or work.k != k or work.n != n:
            work = self._work = _Workspace(k, n, self._weights, self.tension_weight)
            self._impl = None
        key = (n, members)
        if self._impl is None or key != self._key:
            self._impl = self._factory(n)
            self._key, self._last = key, None
            work.exact = None
            self.setups += 1
        start = time.perf_counter()
        P, q = work.pose(J, w_des)
        try:
            tensions, status = self._impl.solve(P, q, lo, hi, J, w_des, work.scaled,
                                                work.scaled_wt)
            if tensions.shape != (n,):
                raise RuntimeError(f"a solution of shape {tensions.shape}")
        except Exception as exc:  # the loop must go on: fall back, and say so
            guess = self._last if self._last is not None and self._last.shape == (n,) else lo
            tensions = projected_gradient(P, q, lo, hi, guess)
            status = f"fallback: {exc}"
            self._impl = None
        solve_us = (time.perf_counter() - start) * 1e6
        wrench = np.dot(J, tensions)
        residual = w_des - wrench
        feasible = self._within(residual, w_des)
        if not feasible:
            # a residual out of tolerance is also what non-finite input gives: say so first
            if not math.isfinite(float(_sum(J, axis=None)) + float(_sum(w_des))) and not (
                    np.all(np.isfinite(J)) and np.all(np.isfinite(w_des))):
                self._impl = None
                self._check_finite(J, w_des)
            exact = self._exact(J, w_des, lo, hi) if self._exact_step else None
            if exact is not None:  # the paper's cost traded the wrench for smaller tensions
                tensions, how = exact
                status = f"{status}; {how}"
                wrench = J @ tensions
                residual = w_des - wrench
                feasible = self._within(residual, w_des)
            solve_us = (time.perf_counter() - start) * 1e6
        self._last = tensions
        return TensionResult(tensions, wrench, residual, feasible, status, solve_us,
                             work.weights, self.tension_weight)

    @staticmethod
    def _check_finite(J: np.ndarray, w: np.ndarray) -> None:
        if not np.all(np.isfinite(J)):
            raise QPInputError("J must be finite (it has NaN or inf)")
        raise QPInputError(f"w_des must be finite, got {w}")

    def _within(self, residual: np.ndarray, w_des: np.ndarray) -> bool:
        a, rel = self.residual_abs, self.residual_rel
        rs = residual.tolist()
        # the common case, every row within the absolute part (a NaN fails: the sum has it)
        if max(map(abs, rs)) <= a and not math.isnan(sum(rs)):
            return True
        return all(abs(r) <= a + rel * abs(w) for r, w in zip(rs, w_des.tolist(), strict=True))

    def _exact(self, J: np.ndarray, w_des: np.ndarray, lo: np.ndarray,
               hi: np.ndarray) -> tuple[np.ndarray, str] | None:
        """The least tensions within the bounds that make the wrench: ``J T = w_des`` as
        equality constraints (DAQP, whatever the backend); failing that (a wrench at the very
        edge of what the bounds allow), the least tensions within the residual tolerance
        (a thousandth inside it: the solver's own precision). None when neither exists."""
        work = self._work
        assert work is not None
        if work.exact is None:  # the paper's tension term alone (daqp leaves it as it is)
            work.exact = ExactStep(2.0 * self.tension_weight * np.eye(work.n), work.k, work.n)
        def band() -> np.ndarray:
            return 0.999 * (self.residual_abs + self.residual_rel * np.abs(w_des))

        return work.exact.solve(J, w_des, band, lo, hi)

    def _validated(self, J: np.ndarray, w_des: Sequence[float] | np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        J = np.asarray(J, dtype=float)
        if J.ndim != 2 or J.shape[0] == 0 or J.shape[1] == 0:
            raise QPInputError(f"J must be a k x n matrix with k, n >= 1, got shape {J.shape}")
        k = J.shape[0]
        w = np.asarray(w_des, dtype=float)
        if w.shape != (k,):
            raise QPInputError(f"w_des must have {k} entries (the rows of J), got {w.shape}")
        if self._weights is not None and self._weights.shape != (k,):
            raise QPInputError(f"wrench_weights must have {k} entries, got "
                               f"{self._weights.shape}")
        return J, w


class _Workspace:
    """The arrays of one problem size (k rows, n cables), kept across cycles: ``P`` and ``q``
    formed in place, the weights as the backends take them (scaled: the same minimiser), and
    the exact step's models."""

    def __init__(self, k: int, n: int, weights: np.ndarray | None, tension_weight: float
                 ) -> None:
        self.k, self.n = k, n
        self.weights = np.ones(k) if weights is None else weights
        self.uniform = bool(np.all(self.weights == self.weights[0]))
        scale = float(self.weights[0]) if self.uniform else 1.0
        self.scaled = self.weights / scale
        self.scaled_wt = tension_weight / scale
        self.diagonal = self.scaled_wt * np.eye(n)
        self.P = np.empty((n, n))
        self.q = np.empty(n)
        self.weighted = np.empty((n, k))
        self.exact: ExactStep | None = None

    def pose(self, J: np.ndarray, w_des: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``P = J' W J + W_T I`` and ``q = -J' W w_des``, scaled, in place."""
        Jw = J.T if self.uniform else np.multiply(J.T, self.scaled, out=self.weighted)
        P = np.dot(Jw, J, out=self.P)  # np.dot: at these sizes half matmul's overhead
        np.add(P, self.diagonal, out=P)
        q = np.dot(Jw, w_des, out=self.q)
        np.negative(q, out=q)
        return P, q


def solve_tensions(J: np.ndarray, w_des: Sequence[float] | np.ndarray,
                   t_min: float | Sequence[float] | np.ndarray,
                   t_max: float | Sequence[float] | np.ndarray,
                   wrench_weights: Sequence[float] | np.ndarray | None = None,
                   tension_weight: float = 1e-3, backend: str = DEFAULT_BACKEND,
                   residual_abs: float = 2.0, residual_rel: float = 0.02) -> TensionResult:
    """Solve the tension QP once for any k x n ``J``; see :class:`TensionSolver`."""
    solver = TensionSolver(backend, wrench_weights, tension_weight, residual_abs, residual_rel)
    return solver.solve(J, w_des, t_min, t_max)
