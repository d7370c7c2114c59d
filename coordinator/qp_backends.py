"""The tension QP's backends (DAQP, OSQP, scipy's bounded least squares), the bounded
fallback, and the exact step's warm DAQP models: the solvers' own code, behind
:class:`coordinator.qp.TensionSolver`."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import numpy as np

from runtime.registry import Registry

BACKENDS = ("daqp", "osqp", "scipy")


class Backend(Protocol):
    """A QP backend's workspace for one problem size (see :data:`QP_BACKENDS`)."""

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
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None  # the bounds set, as given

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
        elif self._bounds is not None and lo is self._bounds[0] and hi is self._bounds[1]:
            self._model.update(H=P, f=q)  # the same bounds (coordinator.qp.Bounds: unwritten)
        else:
            self._model.update(H=P, f=q, bupper=hi, blower=lo)
        self._bounds = (lo, hi)
        x, _, flag, _ = self._model.solve()  # x: a fresh array of floats
        if flag == 1:
            return x, "solved"
        if flag == 2:  # soft-optimal: still a valid point of the bounds
            return x, "inaccurate"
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
        sw = np.sqrt(w)
        a = np.vstack([sw[:, None] * J, math.sqrt(wt) * np.eye(self._n)])
        b = np.concatenate([sw * w_des, np.zeros(self._n)])
        result = self._lsq(a, b, bounds=(lo, hi), method="bvls", tol=1e-12)
        if result.status < 0:
            raise RuntimeError(f"lsq_linear: {result.message}")
        return np.clip(result.x, lo, hi), "solved"


QP_BACKENDS = Registry("QP backend", {"daqp": "coordinator.qp_backends:_Daqp",
                                      "osqp": "coordinator.qp_backends:_Osqp",
                                      "scipy": "coordinator.qp_backends:_Scipy"},
                       group="co3mandr.qp")
"""The QP backends, by name: a class taking the number of cables, with ``solve(P, q, lo, hi,
J, w_des, w, wt) -> (tensions, status)`` minimising ``1/2 T'PT + q'T`` on the box, where
``P = J' diag(w) J + wt I`` and ``q = -J' diag(w) w_des`` (``w`` and ``wt`` scaled alike from
the wrench and tension weights: the same minimiser); more from the entry-point group
``co3mandr.qp``."""


def projected_gradient(P: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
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


class ExactStep:
    """The exact step's two problems (:meth:`coordinator.qp.TensionSolver._exact`) as warm
    DAQP models of one problem size: ``J T = w_des`` as equalities (``exact``), and
    ``|J T - w_des| <= band`` (``within``), on the box. Their bounds live in preallocated
    arrays (the box's part written when the bounds change); a solve updates ``A`` and the
    bounds only. Along a path the answer seldom changes kind from one cycle to the next, so
    after a cycle where neither problem had an answer the wider ``within`` is tried first:
    where it has none, neither has (one solve, not two)."""

    def __init__(self, H: np.ndarray, k: int, n: int) -> None:
        self._H, self._f = H, np.zeros(n)
        self._n = n
        self._upper = {kind: np.empty(n + k) for kind in ("exact", "within")}
        self._lower = {kind: np.empty(n + k) for kind in ("exact", "within")}
        self._senses = {"exact": np.concatenate([np.zeros(n), np.full(k, 5)]).astype(np.intc),
                        "within": np.zeros(n + k, dtype=np.intc)}
        self._models: dict[str, object] = {}
        self._box: tuple[np.ndarray, np.ndarray] | None = None  # the bounds written, as given
        self.last: str | None = "exact"  # the kind of the last answer; None: neither had one

    def __deepcopy__(self, memo: dict[int, object]) -> ExactStep:
        # DAQP's models cannot be copied (as _Daqp's): a copy sets up its own, cold
        k = self._upper["exact"].shape[0] - self._n
        return ExactStep(self._H.copy(), k, self._n)

    def solve(self, J: np.ndarray, w_des: np.ndarray, band: Callable[[], np.ndarray],
              lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, str] | None:
        """The least tensions making the wrench exactly, else within ``band()`` of it (made
        only if asked for), else None."""
        if self._box is None or lo is not self._box[0] or hi is not self._box[1]:
            n = self._n
            for upper, lower in zip(self._upper.values(), self._lower.values(), strict=True):
                upper[:n], lower[:n] = hi, lo
            self._box = (lo, hi)
        within = None
        if self.last is None:  # within first: where it has no answer, exact has none either
            within = self._within(J, w_des, band())
            if within is None:
                return None
        x = self._solve("exact", J, w_des, w_des)
        if x is not None:
            self.last = "exact"
        else:
            x = within if within is not None else self._within(J, w_des, band())
            self.last = None if x is None else "within"
        return None if x is None else (np.minimum(np.maximum(x, lo), hi), self.last or "")

    def _within(self, J: np.ndarray, w_des: np.ndarray, band: np.ndarray) -> np.ndarray | None:
        return self._solve("within", J, w_des + band, w_des - band)

    def _solve(self, kind: str, J: np.ndarray, up: np.ndarray, down: np.ndarray
               ) -> np.ndarray | None:
        import daqp

        upper, lower, n = self._upper[kind], self._lower[kind], self._n
        upper[n:], lower[n:] = up, down
        model = self._models.get(kind)
        if model is None:
            model = daqp.Model()
            flag, _ = model.setup(self._H, self._f, np.ascontiguousarray(J), upper, lower,
                                  self._senses[kind])
            if flag < 0:  # no working set to start from (more equalities than cables)
                return None
            self._models[kind] = model
        else:
            model.update(A=J, bupper=upper, blower=lower)  # type: ignore[attr-defined]
        x, _, flag, _ = model.solve()  # type: ignore[attr-defined]
        if flag in (1, 2):
            return x
        if flag not in (-1, -2, -3):  # not an infeasibility: set the model up anew next time
            self._models.pop(kind)
        return None
