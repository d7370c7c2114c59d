"""The tension QP of the paper, with warm solvers for the control loop.

Every cycle the coordinator solves::

    minimise   sum_k W_k (Wdes_k - (J T)_k)^2  +  W_T sum_j T_j^2
    subject to Tmin_j <= T_j <= Tmax_j

for the k controlled rows of the structure matrix ``J`` (k x n). In standard form this is
``1/2 T' P T + q' T`` with ``P = 2 (J' W J + W_T I)`` and ``q = -2 J' W Wdes``; ``P`` is positive
definite whatever the geometry (``W_T > 0``), so fewer cables than degrees of freedom, parallel
cables or an unreachable wrench still have one best-effort answer.

Backends, chosen by name: ``daqp`` (exact dual active-set, the default: fastest here, see the
README's benchmark), ``osqp`` (operator splitting, the design card's), ``scipy`` (bounded least
squares on the stacked form, a slow exact reference). A :class:`TensionSolver` keeps its
backend's workspace across cycles and rebuilds it only when the set of modules changes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

BACKENDS = ("daqp", "osqp", "scipy")
DEFAULT_BACKEND = "daqp"


class QPInputError(ValueError):
    """Input the QP cannot be posed from: names the argument and what is wrong."""


@dataclass(frozen=True, slots=True)
class TensionResult:
    """One solve: ``tensions`` (n), achieved ``wrench = J @ tensions`` and ``residual =
    w_des - wrench`` (k), ``feasible`` (every residual row within ``abs + rel |w_des|``),
    the backend's ``status`` (``solved``, ``inaccurate``, or ``fallback: why``), the cost
    ``objective`` and the wall time of the solve in microseconds."""

    tensions: np.ndarray
    wrench: np.ndarray
    residual: np.ndarray
    feasible: bool
    status: str
    objective: float
    solve_us: float


def objective(J: np.ndarray, w_des: np.ndarray, tensions: np.ndarray,
              wrench_weights: np.ndarray, tension_weight: float) -> float:
    """The paper's cost at ``tensions``."""
    r = w_des - J @ tensions
    return float(np.dot(wrench_weights * r, r) + tension_weight * np.dot(tensions, tensions))


class _Backend(Protocol):
    def solve(self, P: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              J: np.ndarray, w_des: np.ndarray, w: np.ndarray, wt: float
              ) -> tuple[np.ndarray, str]: ...


class _Daqp:
    """DAQP's workspace: set up once per problem size, then ``update`` each cycle."""

    def __init__(self, n: int) -> None:
        import daqp

        self._model = daqp.Model()
        self._n = n
        self._ready = False
        self._empty = np.zeros((0, n))

    def solve(self, P: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              J: np.ndarray, w_des: np.ndarray, w: np.ndarray, wt: float
              ) -> tuple[np.ndarray, str]:
        if not self._ready:
            self._model.setup(P, q, self._empty, hi, lo)
            self._model.settings = {"iter_limit": 1000}
            self._ready = True
        else:
            self._model.update(H=P, f=q, bupper=hi, blower=lo)
        x, _, flag, _ = self._model.solve()
        if flag == 1:
            return np.asarray(x, dtype=float), "solved"
        if flag == 2:  # soft-optimal: still a valid point of the bounds
            return np.asarray(x, dtype=float), "inaccurate"
        self._ready = False  # rebuild from scratch next time
        raise RuntimeError(f"daqp exit flag {flag}")


class _Osqp:
    """OSQP's workspace: the sparsity of P (dense upper triangle) and A (identity) is fixed for
    a given n, so each cycle only updates values (``Px``, ``q``, ``l``, ``u``) and warm starts."""

    def __init__(self, n: int) -> None:
        import osqp
        import scipy.sparse as sp

        self._osqp, self._sp = osqp, sp
        self._n = n
        self._solver: osqp.OSQP | None = None
        rows, cols = np.triu_indices(n)
        order = np.lexsort((rows, cols))  # CSC order: by column, then by row
        self._triu = (rows[order], cols[order])
        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        self._inaccurate = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)

    def solve(self, P: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              J: np.ndarray, w_des: np.ndarray, w: np.ndarray, wt: float
              ) -> tuple[np.ndarray, str]:
        if self._solver is None:
            sp = self._sp
            solver = self._osqp.OSQP()
            solver.setup(
                sp.csc_matrix((P[self._triu], self._triu), shape=(self._n, self._n)),
                q, sp.identity(self._n, format="csc"), lo, hi,
                verbose=False, eps_abs=1e-7, eps_rel=1e-7, polishing=False, max_iter=4000,
                warm_starting=True, time_limit=0.01,
            )
            self._solver = solver
        else:
            self._solver.update(Px=P[self._triu], q=q, l=lo, u=hi)
        result = self._solver.solve(raise_error=False)
        status = result.info.status_val
        if status == self._solved:
            return np.asarray(result.x, dtype=float), "solved"
        if status == self._inaccurate:
            return np.asarray(result.x, dtype=float), "inaccurate"
        self._solver = None
        raise RuntimeError(f"osqp status {result.info.status}")


class _Scipy:
    """Bounded least squares on the stacked form ``[sqrt(W) J; sqrt(W_T) I] T ~ [sqrt(W) Wdes; 0]``
    (an exact reference, slow; for checks and benchmarks)."""

    def __init__(self, n: int) -> None:
        from scipy.optimize import lsq_linear

        self._lsq = lsq_linear
        self._n = n

    def solve(self, P: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              J: np.ndarray, w_des: np.ndarray, w: np.ndarray, wt: float
              ) -> tuple[np.ndarray, str]:
        sw = np.sqrt(w)
        a = np.vstack([sw[:, None] * J, math.sqrt(wt) * np.eye(self._n)])
        b = np.concatenate([sw * w_des, np.zeros(self._n)])
        result = self._lsq(a, b, bounds=(lo, hi), method="bvls", tol=1e-12)
        if result.status < 0:
            raise RuntimeError(f"lsq_linear: {result.message}")
        return np.clip(result.x, lo, hi), "solved"


_BACKEND_CLASSES: dict[str, type] = {"daqp": _Daqp, "osqp": _Osqp, "scipy": _Scipy}


def _projected_gradient(P: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                        start: np.ndarray, iterations: int = 400) -> np.ndarray:
    """Accelerated projected gradient on the box: bounded work, never raises (the fallback)."""
    step = 1.0 / max(float(np.linalg.norm(P, 2)), 1e-12)
    x = np.clip(start, lo, hi)
    y, t = x.copy(), 1.0
    for _ in range(iterations):
        x_next = np.clip(y - step * (P @ y + q), lo, hi)
        t_next = (1.0 + math.sqrt(1.0 + 4.0 * t * t)) / 2.0
        y = x_next + ((t - 1.0) / t_next) * (x_next - x)
        x, t = x_next, t_next
    return x


def _as_bounds(name: str, value: float | Sequence[float] | np.ndarray, n: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        array = np.full(n, float(array))
    if array.shape != (n,):
        raise QPInputError(f"{name} must be a scalar or have {n} entries, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise QPInputError(f"{name} must be finite, got {array}")
    return array


class TensionSolver:
    """A warm tension-QP solver for the control loop.

    ``solve`` validates its input (QPInputError), then never raises: a backend failure falls
    back to a bounded projected-gradient solve and says so in ``status``. The workspace is kept
    across calls and rebuilt only when ``members`` (or the problem's size) changes; ``setups``
    counts the rebuilds.
    """

    def __init__(self, backend: str = DEFAULT_BACKEND,
                 wrench_weights: Sequence[float] | np.ndarray | None = None,
                 tension_weight: float = 1e-3, residual_abs: float = 2.0,
                 residual_rel: float = 0.02) -> None:
        if backend not in _BACKEND_CLASSES:
            raise QPInputError(f"unknown QP backend {backend!r}; use one of {', '.join(BACKENDS)}")
        if not (math.isfinite(tension_weight) and tension_weight > 0.0):
            raise QPInputError(f"tension_weight must be finite and > 0, got {tension_weight}")
        if not (residual_abs >= 0.0 and residual_rel >= 0.0):
            raise QPInputError("residual tolerances must be >= 0")
        self.backend = backend
        self._weights = None if wrench_weights is None else np.asarray(wrench_weights, float)
        self.tension_weight = float(tension_weight)
        self.residual_abs = float(residual_abs)
        self.residual_rel = float(residual_rel)
        self._impl: _Backend | None = None
        self._key: Hashable = None
        self._last: np.ndarray | None = None
        self.setups = 0

    def reset(self) -> None:
        """Drop the workspace: the next solve sets the backend up anew."""
        self._impl, self._key, self._last = None, None, None

    def solve(self, J: np.ndarray, w_des: Sequence[float] | np.ndarray,
              t_min: float | Sequence[float] | np.ndarray,
              t_max: float | Sequence[float] | np.ndarray,
              members: Hashable = None) -> TensionResult:
        """Solve for the tensions of the k x n structure matrix ``J`` (controlled rows only)."""
        J, w_des, lo, hi, weights = self._validated(J, w_des, t_min, t_max)
        n = J.shape[1]
        key = (n, members)
        if self._impl is None or key != self._key:
            self._impl = _BACKEND_CLASSES[self.backend](n)
            self._key, self._last = key, None
            self.setups += 1
        start = time.perf_counter()
        wt = self.tension_weight
        Jw = J.T * weights
        P = 2.0 * (Jw @ J)
        P[np.diag_indices(n)] += 2.0 * wt
        q = -2.0 * (Jw @ w_des)
        try:
            tensions, status = self._impl.solve(P, q, lo, hi, J, w_des, weights, wt)
            if tensions.shape != (n,) or not np.all(np.isfinite(tensions)):
                raise RuntimeError("non-finite solution")
            tensions = np.clip(tensions, lo, hi)
        except Exception as exc:  # the loop must go on: fall back, and say so
            guess = self._last if self._last is not None and self._last.shape == (n,) else lo
            tensions = _projected_gradient(P, q, lo, hi, guess)
            status = f"fallback: {exc}"
            self._impl = None
        solve_us = (time.perf_counter() - start) * 1e6
        self._last = tensions
        wrench = J @ tensions
        residual = w_des - wrench
        tolerance = self.residual_abs + self.residual_rel * np.abs(w_des)
        return TensionResult(
            tensions=tensions, wrench=wrench, residual=residual,
            feasible=bool(np.all(np.abs(residual) <= tolerance)), status=status,
            objective=objective(J, w_des, tensions, weights, wt), solve_us=solve_us,
        )

    def _validated(self, J: np.ndarray, w_des: Sequence[float] | np.ndarray,
                   t_min: float | Sequence[float] | np.ndarray,
                   t_max: float | Sequence[float] | np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        J = np.asarray(J, dtype=float)
        if J.ndim != 2 or J.shape[0] == 0 or J.shape[1] == 0:
            raise QPInputError(f"J must be a k x n matrix with k, n >= 1, got shape {J.shape}")
        if not np.all(np.isfinite(J)):
            raise QPInputError("J must be finite (it has NaN or inf)")
        k, n = J.shape
        w = np.asarray(w_des, dtype=float)
        if w.shape != (k,):
            raise QPInputError(f"w_des must have {k} entries (the rows of J), got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise QPInputError(f"w_des must be finite, got {w}")
        lo = _as_bounds("t_min", t_min, n)
        hi = _as_bounds("t_max", t_max, n)
        if np.any(lo < 0.0):
            raise QPInputError(f"t_min must be >= 0 (cables cannot push), got {lo}")
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            j = int(bad[0])
            raise QPInputError(f"t_min > t_max for cable {j}: {lo[j]} > {hi[j]}")
        weights = np.ones(k) if self._weights is None else self._weights
        if weights.shape != (k,):
            raise QPInputError(f"wrench_weights must have {k} entries, got {weights.shape}")
        if not np.all(np.isfinite(weights)) or np.any(weights <= 0.0):
            raise QPInputError(f"wrench_weights must be finite and > 0, got {weights}")
        return J, w, lo, hi, weights


def solve_tensions(J: np.ndarray, w_des: Sequence[float] | np.ndarray,
                   t_min: float | Sequence[float] | np.ndarray,
                   t_max: float | Sequence[float] | np.ndarray,
                   wrench_weights: Sequence[float] | np.ndarray | None = None,
                   tension_weight: float = 1e-3, backend: str = DEFAULT_BACKEND,
                   residual_abs: float = 2.0, residual_rel: float = 0.02) -> TensionResult:
    """Solve the tension QP once for any k x n ``J``; see :class:`TensionSolver`."""
    solver = TensionSolver(backend, wrench_weights, tension_weight, residual_abs, residual_rel)
    return solver.solve(J, w_des, t_min, t_max)
