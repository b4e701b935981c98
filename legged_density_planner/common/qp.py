"""One ProxSuite QP solved again and again, warm-started (no rclpy).

    min 0.5 x^T H x + g^T x   s.t.   A x = b,   l <= C x <= u,   l_box <= x <= u_box

:class:`ProxQP` holds a ProxSuite dense or sparse solver of fixed dimensions. The
first solve builds and initialises it (cold); the following ones update its data and
warm-start from the previous result. A warm solve that fails is retried cold once
(a warm start can make ProxSuite report a feasible problem infeasible); a failed or
non-finite result drops the solver, so the next solve starts cold again.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import proxsuite

_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
_MAX_ITER = proxsuite.proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED
_DEFAULT_LIMITS = {"max_iter": 10000, "max_iter_in": 1500}     # ProxSuite 0.8's Settings defaults
_KEYS = ("H", "g", "A", "b", "C", "l", "u", "l_box", "u_box")


class QpResult(NamedTuple):
    x: np.ndarray | None      # the solution (a copy), None unless ok
    ok: bool
    status: str               # "solved", "QP not solved: <ProxSuite status>", "QP solution not finite"
    iterations: int           # ProxSuite's inner iterations (info.iter)
    retried: bool             # the warm solve failed and was retried cold
    outer_iterations: int = 0  # its outer (proximal) iterations (info.iter_ext), what max_iter bounds
    iterate: np.ndarray | None = None  # not solved: ProxSuite's last iterate (a copy) if finite, else None


class ProxQP:
    """A ProxSuite solver of dimensions (n, n_eq, n_in): init on the first solve, update + warm start after.

    ``sparse``: ProxSuite's sparse backend (scipy.sparse matrices), else dense.
    ``box``: the dense solver's box constraints l_box <= x <= u_box.
    ``warm_start``: False makes every solve a cold one on a fresh solver.
    ``constant``: names of the data that keep their initial values (not passed to update).
    ``settings``: ProxSuite settings (eps_abs, max_iter, ...), applied in order to each new solver.
    """

    def __init__(self, n: int, n_eq: int, n_in: int, *, sparse: bool = False, box: bool = False,
                 warm_start: bool = True, constant: tuple = (), **settings):
        unknown = set(constant) - set(_KEYS)
        if unknown:
            raise ValueError(f"constant names unknown QP data {sorted(unknown)}; known: {_KEYS}")
        if sparse and box:
            raise ValueError("box constraints are only used with the dense solver here")
        self.dims = (n, n_eq, n_in, True) if box else (n, n_eq, n_in)
        self.sparse, self.box, self.warm_start = sparse, box, warm_start
        self.constant = tuple(constant)
        self.settings = settings
        self.qp = None
        self._limited = False       # the solver holds a solve's own iteration limits

    def reset(self) -> None:
        """Forget the solver: the next solve is cold."""
        self.qp = None

    def solve(self, H, g, A=None, b=None, C=None, l=None, u=None, l_box=None, u_box=None,  # noqa: E741
              max_iter: int | None = None, max_iter_in: int | None = None) -> QpResult:
        """``max_iter`` (outer iterations) and ``max_iter_in`` (inner ones per outer): this
        solve's limits (a time budget's) instead of the settings'; a warm solve they stop
        (PROXQP_MAX_ITER_REACHED) is not retried cold."""
        limited = max_iter is not None or max_iter_in is not None
        limits = {"max_iter": max_iter, "max_iter_in": max_iter_in} if limited else None
        retried = False
        if self.qp is not None and self.warm_start:
            self._update(H=H, g=g, A=A, b=b, C=C, l=l, u=u, l_box=l_box, u_box=u_box)
            if limited or self._limited:     # this solve's limits, or the settings' back after them
                self._limit(self.qp, limits or {"max_iter": None, "max_iter_in": None})
            self.qp.solve()
            status = self.qp.results.info.status
            retried = status != _SOLVED and not (limited and status == _MAX_ITER)
        self._limited = limited
        if self.qp is None or retried or not self.warm_start:
            self._init(H, g, A, b, C, l, u, l_box, u_box, limits)
        info = self.qp.results.info
        counts = (int(info.iter), retried, int(info.iter_ext))
        if info.status != _SOLVED:
            last = self.qp.results.x
            iterate = last.copy() if np.all(np.isfinite(last)) else None
            self.qp = None
            return QpResult(None, False, f"QP not solved: {info.status.name}", *counts, iterate)
        x = self.qp.results.x
        if not np.all(np.isfinite(x)):
            self.qp = None
            return QpResult(None, False, "QP solution not finite", *counts)
        return QpResult(x.copy(), True, "solved", *counts)

    def _limit(self, qp, limits: dict) -> None:
        """This solve's iteration limits (None: the settings' value, else ProxSuite's default)."""
        for name, value in limits.items():
            if value is None:
                value = self.settings.get(name, _DEFAULT_LIMITS[name])
            setattr(qp.settings, name, int(value))

    def _init(self, H, g, A, b, C, l, u, l_box, u_box, limits: dict | None = None) -> None:  # noqa: E741
        backend = proxsuite.proxqp.sparse if self.sparse else proxsuite.proxqp.dense
        qp = backend.QP(*self.dims)
        for name, value in self.settings.items():
            setattr(qp.settings, name, value)
        if limits:
            self._limit(qp, limits)
        if self.box:
            qp.init(H, g, A, b, C, l, u, l_box, u_box)
        else:
            qp.init(H, g, A, b, C, l, u)
        qp.solve()
        if self.warm_start:
            # only now is there a previous result (ProxSuite 0.8 crashes warm-starting without one)
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self.qp = qp

    def _update(self, **data) -> None:
        self.qp.update(**{k: v for k, v in data.items() if v is not None and k not in self.constant})
