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

from runtime.registry import Registry

BACKENDS = ("daqp", "osqp", "scipy")
_sum, _min, _max = np.add.reduce, np.minimum.reduce, np.maximum.reduce
DEFAULT_BACKEND = "daqp"


class QPInputError(ValueError):
    """Input the QP cannot be posed from: names the argument and what is wrong."""


@dataclass(frozen=True, slots=True)
class TensionResult:
    """One solve: ``tensions`` (n), achieved ``wrench = J @ tensions`` and ``residual =
    w_des - wrench`` (k), ``feasible`` (exactly when every residual row of the tensions
    returned is within ``abs + rel |w_des|``), the backend's ``status`` (``solved``,
    ``inaccurate``, or ``fallback: why``; with ``; exact`` or ``; within`` when the exact
    step replaced the paper's answer), the wall time of the solve in microseconds (the exact
    step included), and the weights that give the paper's cost, :attr:`objective`."""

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

    def __deepcopy__(self, memo: dict[int, object]) -> _Daqp:
        # DAQP's model cannot be copied: a copy sets up its own at its first solve (the QP is
        # strictly convex, so its answer does not depend on the warm start)
        return _Daqp(self._n)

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

    def __deepcopy__(self, memo: dict[int, object]) -> _Osqp:
        return _Osqp(self._n)  # as _Daqp's: its own workspace at its first solve

    def solve(self, P: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              J: np.ndarray, w_des: np.ndarray, w: np.ndarray, wt: float
              ) -> tuple[np.ndarray, str]:
        x, status = self._solve(P, q, lo, hi)
        return np.minimum(np.maximum(x, lo), hi), status  # ADMM meets the bounds to tolerance

    def _solve(self, P: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray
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
        sw = np.sqrt(w / 2.0)  # the solver hands backends twice the wrench weights
        a = np.vstack([sw[:, None] * J, math.sqrt(wt) * np.eye(self._n)])
        b = np.concatenate([sw * w_des, np.zeros(self._n)])
        result = self._lsq(a, b, bounds=(lo, hi), method="bvls", tol=1e-12)
        if result.status < 0:
            raise RuntimeError(f"lsq_linear: {result.message}")
        return np.clip(result.x, lo, hi), "solved"


QP_BACKENDS = Registry("QP backend", {"daqp": "coordinator.qp:_Daqp",
                                      "osqp": "coordinator.qp:_Osqp",
                                      "scipy": "coordinator.qp:_Scipy"}, group="co3mandr.qp")
"""The QP backends, by name: a class taking the number of cables, with ``solve(P, q, lo, hi,
J, w_des, w, wt) -> (tensions, status)`` (``w`` twice the wrench weights); more from the
entry-point group ``co3mandr.qp``."""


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
    return array


class TensionSolver:
    """A warm tension-QP solver for the control loop.

    ``solve`` validates its input (QPInputError), then never raises: a backend failure falls
    back to a bounded projected-gradient solve and says so in ``status``. When the paper's
    cost leaves a residual out of tolerance (it trades a little wrench for smaller tensions,
    which at the edge of the workspace can be a lot) and ``exact`` is on, the exact step
    (:meth:`_exact`) returns the least tensions that make the wrench, if any exist: the
    tensions returned and ``feasible`` always agree. The workspace is kept
    across calls and rebuilt only when ``members`` (or the problem's size) changes; ``setups``
    counts the rebuilds. The hot path costs a dozen small numpy operations around the backend
    (``bench qp`` measures it beside the bare DAQP solve).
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
        self._impl: _Backend | None = None
        self._key: Hashable = None
        self._last: np.ndarray | None = None
        self._exact_step = exact
        self._diagonal: np.ndarray | None = None
        # the wrench weights, and twice them (what P and q are built from), per row count
        self._plain: dict[int, np.ndarray] = {}
        self._twice: dict[int, np.ndarray] = {}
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
        """Solve for the tensions of the k x n structure matrix ``J`` (controlled rows only)."""
        J, w_des, lo, hi, weights = self._validated(J, w_des, t_min, t_max)
        n = J.shape[1]
        key = (n, members)
        if self._impl is None or key != self._key:
            self._impl = self._factory(n)
            self._key, self._last = key, None
            self.setups += 1
        start = time.perf_counter()
        wt = self.tension_weight
        Jw = J.T * weights  # weights: twice the wrench weights, see _validated
        P = Jw @ J
        P += self._regulariser(n)
        q = Jw @ w_des
        np.negative(q, out=q)
        try:
            tensions, status = self._impl.solve(P, q, lo, hi, J, w_des, weights, wt)
            if tensions.shape != (n,):
                raise RuntimeError(f"a solution of shape {tensions.shape}")
        except Exception as exc:  # the loop must go on: fall back, and say so
            guess = self._last if self._last is not None and self._last.shape == (n,) else lo
            tensions = _projected_gradient(P, q, lo, hi, guess)
            status = f"fallback: {exc}"
            self._impl = None
        solve_us = (time.perf_counter() - start) * 1e6
        wrench = J @ tensions
        residual = w_des - wrench
        feasible = self._within(residual, w_des)
        if not feasible:
            # a residual out of tolerance is also what non-finite input gives: say so first
            if not (np.all(np.isfinite(J)) and np.all(np.isfinite(w_des))):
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
                             self._plain[J.shape[0]], wt)

    def _regulariser(self, n: int) -> np.ndarray:
        if self._diagonal is None or self._diagonal.shape[0] != n:
            self._diagonal = 2.0 * self.tension_weight * np.eye(n)
        return self._diagonal

    @staticmethod
    def _check_finite(J: np.ndarray, w: np.ndarray) -> None:
        if not np.all(np.isfinite(J)):
            raise QPInputError("J must be finite (it has NaN or inf)")
        raise QPInputError(f"w_des must be finite, got {w}")

    def _within(self, residual: np.ndarray, w_des: np.ndarray) -> bool:
        a, rel = self.residual_abs, self.residual_rel
        for r, w in zip(residual.tolist(), w_des.tolist(), strict=True):
            if not abs(r) <= a + rel * abs(w):  # NaN fails too
                return False
        return True

    def _exact(self, J: np.ndarray, w_des: np.ndarray, lo: np.ndarray,
               hi: np.ndarray) -> tuple[np.ndarray, str] | None:
        """The least tensions within the bounds that make the wrench: ``J T = w_des`` as
        equality constraints (DAQP, whatever the backend); failing that (a wrench at the very
        edge of what the bounds allow), the least tensions within the residual tolerance
        (a thousandth inside it: the solver's own precision). None when neither exists."""
        import daqp

        k, n = J.shape
        H = self._regulariser(n)  # the paper's tension term alone (daqp leaves it as it is)
        f = np.zeros(n)
        band = 0.999 * (self.residual_abs + self.residual_rel * np.abs(w_des))
        for name, width, sense in (("exact", np.zeros(k), 5), ("within", band, 0)):
            upper = np.concatenate([hi, w_des + width])
            lower = np.concatenate([lo, w_des - width])
            senses = np.concatenate([np.zeros(n), np.full(k, sense)]).astype(np.intc)
            x, _, flag, _ = daqp.solve(H, f, J, upper, lower, senses)
            if flag in (1, 2):
                return np.minimum(np.maximum(np.asarray(x, dtype=float), lo), hi), name
        return None

    def _validated(self, J: np.ndarray, w_des: Sequence[float] | np.ndarray,
                   t_min: float | Sequence[float] | np.ndarray,
                   t_max: float | Sequence[float] | np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        J = np.asarray(J, dtype=float)
        if J.ndim != 2 or J.shape[0] == 0 or J.shape[1] == 0:
            raise QPInputError(f"J must be a k x n matrix with k, n >= 1, got shape {J.shape}")
        k, n = J.shape
        w = np.asarray(w_des, dtype=float)
        if w.shape != (k,):
            raise QPInputError(f"w_des must have {k} entries (the rows of J), got {w.shape}")
        lo = _as_bounds("t_min", t_min, n)
        hi = _as_bounds("t_max", t_max, n)
        weights = self._twice.get(k)
        if weights is None:
            if self._weights is not None and self._weights.shape != (k,):
                raise QPInputError(f"wrench_weights must have {k} entries, got "
                                   f"{self._weights.shape}")
            self._plain[k] = np.ones(k) if self._weights is None else self._weights
            weights = self._twice[k] = 2.0 * self._plain[k]
        # one reduction on the hot path (NaN fails it too); the precise checks say what is wrong
        if not (float(_min(np.minimum(lo, hi - lo))) >= 0.0 and math.isfinite(float(_sum(hi)))):
            for name, bound in (("t_min", lo), ("t_max", hi)):
                if not np.all(np.isfinite(bound)):
                    raise QPInputError(f"{name} must be finite, got {bound}")
            if float(lo.min()) < 0.0:
                raise QPInputError(f"t_min must be >= 0 (cables cannot push), got {lo}")
            j = int(np.flatnonzero(lo > hi)[0])
            raise QPInputError(f"t_min > t_max for cable {j}: {lo[j]} > {hi[j]}")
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
