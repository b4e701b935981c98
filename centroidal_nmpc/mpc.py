"""Nonlinear MPC on the centroidal model: an SQP whose QPs ProxSuite solves (no rclpy).

Each SQP iteration (real-time iteration: one per update by default):
  1. the linearisation point: the input guess U (the previous solution shifted by the
     nodes elapsed) and states: for the sparse form the previous solution's states,
     shifted the same way, from the measured x0 (multiple shooting); for the condensed
     form, and the sparse form's first update, the rollout of U from x0 (single shooting);
  2. linearise the model there (analytic Jacobians, explicit Euler), with the gaps
     between each node's model step and the next node's state (the defects);
  3. build the QP in the deviations from that point, either keeping the state
     deviations as variables with the linearised dynamics as equality constraints
     (``qp_form="sparse"``, ProxSuite's sparse solver), or condensing them away
     (``"condensed"``: X = Xbar + S dU, dense in the 12 N forces, ProxSuite's dense
     solver, warm-started):
        min  |X - X_ref|_Q^2 + |U - U_ref|_R^2
        s.t. |fx|, |fy| <= mu fz   (friction pyramid, every leg and node)
             fz_min <= fz <= fz_max on stance feet (box), f = 0 on swinging feet
             (their variables are decoupled in the cost and start at zero);
  4. U <- U + dU (and the sparse form's states X <- X + dX, the next update's point);
     the predicted trajectory is the nonlinear rollout of the new U.
A failed or non-finite QP keeps the shifted previous solution, and is counted.
About the same point (a first update) both forms solve the same QP (the tests check they
agree). Multiple shooting, measured: over a 1 s horizon single shooting's rollout drifted
far from the reference (cost gradients of 6e4), QPs ran out of iterations and the robot fell
(benchmarks/bench_speed.py). The sparse one, over the
stance feet's forces only, is the default because it measured faster while trotting
(benchmarks/bench_nmpc.py, README "Sparse QP, chosen by measurement").
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from centroidal_nmpc import kernels
from centroidal_nmpc.model import NU, NX, CentroidalModel
from legged_density_planner.common.qp import ProxQP


@dataclass(frozen=True)
class MpcSettings:
    nodes: int = 17                  # horizon N (N * dt >= 0.5 s)
    dt: float = 0.03                 # s per node
    mu: float = 0.5                  # friction coefficient of the pyramid (MuJoCo feet: 0.8)
    fz_min: float = 0.0              # N on stance feet
    fz_max: float = 160.0            # N
    w_pos: tuple = (150.0, 150.0, 200.0)
    w_rpy: tuple = (100.0, 100.0, 50.0)
    w_vel: tuple = (10.0, 10.0, 5.0)      # on the CoM velocity (h_lin / m)
    w_omega: tuple = (1.0, 1.0, 2.0)      # on the angular momentum divided by the inertia diag
    w_force: float = 1e-4                 # regularisation toward gravity compensation
    sqp_iterations: int = 1
    qp_form: str = "sparse"               # sparse (states kept, ProxSuite sparse) | condensed (dense)
    qp_eps_abs: float = 1e-5
    qp_max_iter: int = 200
    max_consecutive_failures: int = 5
    time_budget_ms: float = 0.0           # ms of the run's clock an update may take (realtime: see
                                          # ClockRate); 0: the iteration bounds only
    update_period: float = 0.0            # s between updates (at most dt); 0: dt, an update per node

    def __post_init__(self):
        if self.nodes < 2:
            raise ValueError(f"nodes must be >= 2, got {self.nodes}")
        if not (0.001 <= self.dt <= 0.2):
            raise ValueError(f"dt must be in [0.001, 0.2] s, got {self.dt}")
        if not (0.0 < self.mu <= 2.0):
            raise ValueError(f"mu must be in (0, 2], got {self.mu}")
        if not (0.0 <= self.fz_min < self.fz_max):
            raise ValueError(f"need 0 <= fz_min < fz_max, got {self.fz_min}, {self.fz_max}")
        if self.sqp_iterations < 1:
            raise ValueError(f"sqp_iterations must be >= 1, got {self.sqp_iterations}")
        if self.qp_form not in ("condensed", "sparse"):
            raise ValueError(f"qp_form must be 'condensed' or 'sparse', got {self.qp_form!r}")
        if not (0.0 <= self.time_budget_ms < 1e5):
            raise ValueError(f"time_budget_ms must be in [0, 1e5), got {self.time_budget_ms}")
        if not (self.update_period == 0.0 or 0.001 <= self.update_period <= self.dt):
            raise ValueError(f"update_period must be 0 (dt) or in [0.001, dt = {self.dt}] s, got {self.update_period}")

    @property
    def horizon(self) -> float:
        return self.nodes * self.dt

    @property
    def period(self) -> float:
        """s between updates: ``update_period``, or dt."""
        return self.update_period or self.dt


@dataclass(frozen=True)
class MpcProblem:
    """One update's data: initial state, reference, foot positions and contacts per node."""

    x0: np.ndarray          # (12,)
    x_ref: np.ndarray       # (N + 1, 12)
    feet: np.ndarray        # (N, 4, 3) foot positions used at each node (world)
    contacts: np.ndarray    # (N, 4) bool


@dataclass(frozen=True)
class MpcSolution:
    forces: np.ndarray      # (N, 12)
    states: np.ndarray      # (N + 1, 12) nonlinear prediction
    contacts: np.ndarray    # (N, 4)
    ok: bool                # the last QP solved
    status: str
    qp_iterations: int
    timings_ms: dict        # model (rollout + linearisation), build (condensing), solve
    failures_in_a_row: int

    @property
    def request_stand(self) -> bool:
        return self.failures_in_a_row > 0 and not self.ok and self.status.startswith("repeated")


def gravity_forces(model: CentroidalModel, contacts, feet=None, com=None) -> np.ndarray:
    """(N, 12): forces that hold the body still, the reference the inputs are regularised to.

    With foot positions, per node the minimum-norm forces of the stance feet whose
    total is m g and whose moment about the CoM is zero (static equilibrium; where the
    stance cannot make that moment, as a trot's two feet about the line through them, the
    least moment with the whole weight carried: the closed form of
    :func:`centroidal_nmpc.kernels.gravity_shares`); without, the weight shared equally.
    """
    contacts = np.atleast_2d(contacts)
    n = contacts.shape[0]
    weight = model.mass * model.gravity
    u = np.zeros((n, 4, 3))
    if feet is None:
        n_stance = np.maximum(contacts.sum(axis=1, keepdims=True), 1)
        u[:, :, 2] = contacts * (weight / n_stance)
        return u.reshape(n, NU)
    return kernels.gravity_shares(contacts.astype(float), np.asarray(feet, float), np.asarray(com, float),
                                  float(weight))


def friction_matrix(mu: float) -> np.ndarray:
    """Rows C f <= 0 of the friction pyramid for one foot."""
    return np.array([[1.0, 0.0, -mu], [-1.0, 0.0, -mu], [0.0, 1.0, -mu], [0.0, -1.0, -mu]])


@dataclass
class _Workspace:
    U: np.ndarray | None = None
    X: np.ndarray | None = None           # the sparse form's last solved state trajectory (N + 1, 12)
    stamp: float | None = None            # the run's time of U's first node (None: not known)
    qp: ProxQP | None = None              # the condensed form's warm-started dense solver
    failures_in_a_row: int = 0
    failures_total: int = 0
    cold_retries: int = 0
    solves: int = 0
    budget_exhausted: int = 0             # updates the time budget cut short
    qp_times: list = field(default_factory=list)   # (ms per outer, ms per inner iteration, outer
                                                    # iterations) of recent uncut QPs (the budget's caps)


CONDENSED_EPS_PRIMAL_INF = 1e-5    # the dense solver's primal-infeasibility tolerance (_solve_qp)
QP_TIME_SAMPLES = 15     # uncut QPs whose times per iteration the budget's caps use (median)


class ClockRate:
    """Seconds of the run's clock per wall second, from the (wall, stamp) pairs of the last
    ``samples`` updates, within [``lowest``, 1]; 1 until two are seen or after the clock went
    back (a new run). A budget in the run's time is ``budget / rate`` wall seconds: a
    simulation that keeps real time (rate 1, and every robot) gives the wall budget, and one
    that runs slower than real time gives more wall time, since a plan is late only once the
    simulated robot has moved on by the budget. Only meaningful where the clock does not wait
    for the NMPC (realtime); in lockstep the rate would measure the NMPC itself."""

    def __init__(self, samples: int = 8, lowest: float = 0.1, clock=time.perf_counter):
        self.samples, self.lowest, self.clock = samples, lowest, clock
        self._points: list[tuple[float, float]] = []

    def observe(self, stamp: float, wall: float | None = None) -> float:
        """The rate after this update's (``wall``: its wall time, default ``clock()``, s)."""
        wall = self.clock() if wall is None else wall
        if self._points and stamp < self._points[-1][1]:
            self._points.clear()
        self._points.append((wall, stamp))
        del self._points[:-self.samples]
        (w0, s0), (w1, s1) = self._points[0], self._points[-1]
        return 1.0 if w1 <= w0 else min(max((s1 - s0) / (w1 - w0), self.lowest), 1.0)


class CentroidalNMPC:
    """Model (constant) + workspace (warm start, counters): reset() keeps the model."""

    def __init__(self, model: CentroidalModel, settings: MpcSettings | None = None):
        self.model = model
        self.settings = settings or MpcSettings()
        s, n = self.settings, self.settings.nodes
        self.n_var = n * NU
        self.friction = friction_matrix(s.mu)                            # (4, 3): one foot's pyramid
        self.C = np.kron(np.eye(4 * n), self.friction)                    # (16 N, 12 N)
        inertia_diag = np.diag(model.inertia_body)
        w_x = np.concatenate([s.w_pos, s.w_rpy, np.asarray(s.w_vel) / model.mass ** 2,
                              np.asarray(s.w_omega) / inertia_diag ** 2])
        self.Q = np.tile(w_x, n)                                          # diagonal, nodes 1..N
        self.R = s.w_force
        self.ws = _Workspace()
        self._deadline, self._budget_hit, self._inexact = math.inf, False, False     # this update's (see solve)
        self.clock_rate = ClockRate()
        self.budget_wall_ms = 0.0             # the last update's budget in wall ms (0: none)

    def reset(self) -> None:
        self.ws = _Workspace()

    @property
    def failures_total(self) -> int:
        return self.ws.failures_total

    # ---- pieces ---------------------------------------------------------------------
    def rollout(self, x0, U, feet) -> np.ndarray:
        """X (N + 1, 12) of ``model.step`` node after node (a numba kernel: test/test_nmpc_kernels.py)."""
        m = self.model
        return kernels.rollout(np.asarray(x0, float), np.asarray(U, float), np.asarray(feet, float),
                               float(self.settings.dt), float(m.mass), float(m.gravity), m.inertia_body_inv)

    def steps(self, X, U, feet) -> np.ndarray:
        """(N, 12): each node's model step from its own state, x_k + dt f(x_k, u_k, feet_k), for X
        (N, 12) (a numba kernel: the multiple-shooting defects)."""
        m = self.model
        return kernels.steps(np.asarray(X, float), np.asarray(U, float), np.asarray(feet, float),
                             float(self.settings.dt), float(m.mass), float(m.gravity), m.inertia_body_inv)

    def linearise(self, X, U, feet) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) (N, 12, 12) of the Euler step at each node along (X[:-1], U): the model's
        analytic Jacobians as a numba kernel (test/test_nmpc_kernels.py)."""
        m = self.model
        return kernels.step_jacobians(np.asarray(X, float), np.asarray(U, float), np.asarray(feet, float),
                                      float(self.settings.dt), float(m.mass), m.inertia_body_inv)

    def condense(self, X, U, feet) -> np.ndarray:
        """S (12 N x 12 N): d x_{k+1} / d u_j, lower block triangular."""
        n = self.settings.nodes
        A, B = self.linearise(X[:-1], U, feet)
        S = np.zeros((n * NX, n * NU))
        S[0:NX, 0:NU] = B[0]
        for k in range(1, n):      # block row k = A_k (block row k-1), plus B_k on the diagonal
            rows, prev = slice(k * NX, (k + 1) * NX), slice((k - 1) * NX, k * NX)
            S[rows, :k * NU] = A[k] @ S[prev, :k * NU]
            S[rows, k * NU:(k + 1) * NU] = B[k]
        return S

    def initial_guess(self, problem: MpcProblem, U_grav: np.ndarray, stamp: float | None = None) -> np.ndarray:
        """The previous solution shifted to this update's nodes: by the nodes elapsed since it
        (rounded; one without stamps), so an update every ``update_period`` < dt shifts by none
        or one, and a late one by as many as it missed."""
        if self.ws.U is None:
            return U_grav
        shift = self._shift(stamp)
        U = np.vstack([self.ws.U[shift:], np.repeat(self.ws.U[-1:], shift, axis=0)])
        # legs whose contact changed take the gravity share; swinging legs carry nothing
        mask = np.repeat(problem.contacts, 3, axis=1)
        U = np.where(mask, U, 0.0)
        fresh = np.repeat(problem.contacts & ~(U.reshape(-1, 4, 3)[:, :, 2] > 0), 3, axis=1)
        return np.where(fresh, U_grav, U)

    def _shift(self, stamp: float | None) -> int:
        """Nodes elapsed since the previous solution (rounded, within [0, N]; 1 without stamps)."""
        if stamp is None or self.ws.stamp is None:
            return 1
        return min(max(int(round((stamp - self.ws.stamp) / self.settings.dt)), 0), self.settings.nodes)

    def initial_states(self, problem: MpcProblem, U: np.ndarray, stamp: float | None = None) -> np.ndarray:
        """The sparse form's linearisation states (N + 1, 12): the previous solved state trajectory
        shifted as the inputs are (:meth:`initial_guess`), from the measured x0 at node 0 and
        continued past its end by the model from its last state; without one, the rollout of ``U``
        from x0 (single shooting, as the condensed form always linearises)."""
        if self.ws.X is None:
            return self.rollout(problem.x0, U, problem.feet)
        X = self.ws.X[self._shift(stamp):].copy()
        X[0] = problem.x0
        kept = len(X) - 1
        if kept < self.settings.nodes:
            tail = self.rollout(X[-1], U[kept:], problem.feet[kept:])[1:]
            X = np.vstack([X, tail])
        return X

    def _bounds(self, contacts) -> tuple[np.ndarray, np.ndarray]:
        """Box on the forces: fz in [fz_min, fz_max] on stance feet; loose on swinging feet,
        whose forces are pinned to zero by decoupling them in the cost (see :meth:`solve`):
        a box of zero width makes ProxSuite report primal infeasibility."""
        s = self.settings
        lo = np.zeros((contacts.shape[0], 4, 3))
        hi = np.zeros_like(lo)
        big = s.fz_max * s.mu
        lo[:, :, 0] = lo[:, :, 1] = np.where(contacts, -big, -1.0)
        hi[:, :, 0] = hi[:, :, 1] = np.where(contacts, big, 1.0)
        lo[:, :, 2] = np.where(contacts, s.fz_min, -1.0)
        hi[:, :, 2] = np.where(contacts, s.fz_max, 1.0)
        return lo.ravel(), hi.ravel()

    # ---- the update -----------------------------------------------------------------
    def solve(self, problem: MpcProblem, stamp: float | None = None) -> MpcSolution:
        """One update. With ``time_budget_ms`` the SQP stops once the budget is spent (keeping
        its last solved iterate), and each QP's outer and inner iteration limits are what the
        rest of the budget allows at the median times per iteration of recent uncut QPs; a QP
        those limits stop gives its last iterate, made feasible (:meth:`_project`), and ends
        the SQP ("inexact: ..."; without a finite iterate the update fails: the shifted
        previous solution). ``budget_exhausted`` counts the cut updates. Without a budget
        (lockstep) only the iteration bounds apply, and the update is repeatable. ``stamp``: the
        state's time on the run's clock; with it the budget is in that clock's time
        (:class:`ClockRate`), without it in wall time."""
        s, n = self.settings, self.settings.nodes
        self._check(problem)
        self.budget_wall_ms = 0.0
        if s.time_budget_ms > 0:
            rate = self.clock_rate.observe(stamp) if stamp is not None else 1.0
            self.budget_wall_ms = s.time_budget_ms / rate
        self._deadline = time.perf_counter() + self.budget_wall_ms * 1e-3 if self.budget_wall_ms else math.inf
        self._budget_hit = self._inexact = False
        timings = {"model": 0.0, "build": 0.0, "solve": 0.0}
        U_ref = gravity_forces(self.model, problem.contacts, problem.feet, problem.x_ref[:-1, 0:3])
        U = self.initial_guess(problem, U_ref, stamp)
        lo, hi = self._bounds(problem.contacts)
        swing = np.flatnonzero(~np.repeat(problem.contacts.ravel(), 3))
        X_lin = self.initial_states(problem, U, stamp) if s.qp_form == "sparse" else None
        ok, status, iters = True, "solved", 0
        for k in range(s.sqp_iterations):
            if k > 0 and time.perf_counter() >= self._deadline:
                self._budget_hit = True
                status = f"solved (time budget spent after {k} of {s.sqp_iterations} SQP iterations)"
                break
            if s.qp_form == "sparse":
                dU, dX, ok, status, it, t_iter = self._sparse_iteration(problem, X_lin, U, U_ref, lo, hi, swing)
                for key in timings:
                    timings[key] += t_iter[key]
                iters += it
                if not ok:
                    break
                U = U + dU.reshape(n, NU)
                X_lin = None if dX is None else X_lin + np.vstack([np.zeros((1, NX)), dX.reshape(n, NX)])
                if self._inexact:           # an unfinished QP's iterate: made feasible, and the SQP ends
                    U = self._project(U, problem.contacts, lo, hi)
                    X_lin = None
                    break
                if X_lin is None:           # the dense retry (single shooting): relinearise on the rollout
                    X_lin = self.rollout(problem.x0, U, problem.feet)
                continue
            t0 = time.perf_counter()
            X = self.rollout(problem.x0, U, problem.feet)
            S = self.condense(X, U, problem.feet)
            t1 = time.perf_counter()
            H, g, upper, box_lo, box_hi = self._condensed_qp(S, X, U, U_ref, lo, hi, swing, problem)
            t2 = time.perf_counter()
            dU, ok, status, it = self._solve_qp(H, g, upper, box_lo, box_hi)
            t3 = time.perf_counter()
            timings["model"] += (t1 - t0) * 1e3
            timings["build"] += (t2 - t1) * 1e3
            timings["solve"] += (t3 - t2) * 1e3
            iters += it
            if not ok:
                break
            U = U + dU.reshape(n, NU)
        self.ws.solves += 1
        if self._budget_hit:
            self.ws.budget_exhausted += 1
            if not ok:
                status = f"time budget exhausted ({s.time_budget_ms:g} ms): {status}"
        self.ws.X = X_lin if ok else None
        if ok:
            self.ws.U = U
            self.ws.failures_in_a_row = 0
        else:
            self.ws.failures_total += 1
            self.ws.failures_in_a_row += 1
            # the fallback (shifted previous solution, gravity shares) within the force box: the
            # gravity shares about a reference CoM far from the feet can exceed fz_max
            U = np.clip(self.initial_guess(problem, U_ref, stamp).ravel(), lo, hi).reshape(n, NU)
            self.ws.U = U
            if self.ws.failures_in_a_row >= s.max_consecutive_failures:
                status = f"repeated failures ({self.ws.failures_in_a_row}): {status}"
        self.ws.stamp = stamp
        t0 = time.perf_counter()
        X = self.rollout(problem.x0, U, problem.feet)
        timings["model"] += (time.perf_counter() - t0) * 1e3
        return MpcSolution(forces=U, states=X, contacts=problem.contacts.copy(), ok=ok, status=status,
                           qp_iterations=iters, timings_ms=timings,
                           failures_in_a_row=self.ws.failures_in_a_row)

    def _solve_qp(self, H, g, upper, box_lo, box_hi):
        """The condensed QP on ProxSuite's dense solver (box on dU), warm-started across updates.

        The warm start from the previous QP can make ProxSuite 0.8 report a feasible problem
        infeasible (dU = 0 is always feasible here): ProxQP retries it cold, counted here. So can
        its default primal-infeasibility tolerance on a cold start (a trot's first QP with exactly
        vertical gravity shares), hence CONDENSED_EPS_PRIMAL_INF: tighter than the default, not so
        tight that a hopeless retry runs on past the iteration bound the tests assert (README
        "Sparse QP, chosen by measurement" has the measured iterations)."""
        n_in = self.C.shape[0]
        lower = np.full(n_in, -1e20)
        if self.ws.qp is None:
            self.ws.qp = ProxQP(self.n_var, 0, n_in, box=True, constant=("C",),
                                eps_abs=self.settings.qp_eps_abs, max_iter=self.settings.qp_max_iter,
                                eps_primal_inf=CONDENSED_EPS_PRIMAL_INF, verbose=False)
        caps = self._iteration_caps()
        t0 = time.perf_counter()
        r = self.ws.qp.solve(H, g, None, None, self.C, lower, upper, box_lo, box_hi, **caps)
        self._note_qp_time((time.perf_counter() - t0) * 1e3, r, caps)
        self.ws.cold_retries += r.retried
        self._budget_hit |= self._budget_cut(caps, r)
        return r.x, r.ok, r.status, r.iterations

    def _condensed_qp(self, S, X, U, U_ref, lo, hi, swing, problem):
        """(H, g, upper, box_lo, box_hi) of the condensed QP in dU."""
        err = (X[1:] - problem.x_ref[1:]).ravel()
        SQ = S.T * self.Q
        H = SQ @ S
        H[np.diag_indices_from(H)] += self.R
        g = SQ @ err + self.R * (U - U_ref).ravel()
        # swinging feet: dU = 0 is the unconstrained optimum of a decoupled unit term
        H[swing, :] = 0.0
        H[:, swing] = 0.0
        H[swing, swing] = 1.0
        g[swing] = 0.0
        u_flat = U.ravel()
        return H, g, -self.C @ u_flat, lo - u_flat, hi - u_flat      # C (U + dU) <= 0

    def _sparse_iteration(self, problem, X, U, U_ref, lo, hi, swing):
        """The QP with the state deviations kept as variables (sparse, ProxSuite sparse), about
        the states ``X`` (:meth:`initial_states`) and inputs ``U``: multiple shooting.

        z = (dx_1..dx_N, du of the stance feet); dx_{k+1} = A_k dx_k + B_k du_k + d_k (dx_0 = 0),
        with d_k = F(x_k, u_k) - x_{k+1} the gap between each node's model step and the next
        node's state (zero about a rollout, where this is the condensed form's QP). Linearised
        about the previous solution's states rather than a rollout of its inputs, a long horizon
        does not inherit the open-loop drift of the rollout: over 1 s (34 x 0.03 s) the rollout
        drifted far enough for cost gradients of 6e4 and QPs that ran out of iterations. A
        swinging foot's force is no variable: it stays zero (the condensed form pins it with a
        decoupled unit cost, the same optimum), and so do its friction and box rows, about half
        of the QP in a trot. The default form (see the module docstring for the measurement).
        Returns (dU, dX (N x 12, None after the dense retry), ok, status, iterations, timings)."""
        import scipy.sparse as sp

        n = self.settings.nodes
        nx = n * NX
        t0 = time.perf_counter()
        A, B = self.linearise(X[:-1], U, problem.feet)
        defects = self.steps(X[:-1], U, problem.feet) - X[1:]
        t1 = time.perf_counter()
        stance = np.flatnonzero(problem.contacts.ravel())               # the (node, leg) pairs in stance
        force = (3 * stance[:, None] + np.arange(3)).ravel()           # their force entries in U.ravel()
        nu = force.size
        # dx_{k+1} - A_k dx_k - B_k du_k = 0, built as CSC arrays in one kernel pass
        Aeq = sp.csc_matrix(kernels.dynamics_constraints(A, B, force.astype(np.int64)), shape=(nx, nx + nu))
        u_flat = U.ravel()
        n_z = nx + nu
        H = sp.csc_matrix((np.concatenate([self.Q, np.full(nu, self.R)]), np.arange(n_z), np.arange(n_z + 1)),
                          shape=(n_z, n_z))
        g = np.concatenate([self.Q * (X[1:] - problem.x_ref[1:]).ravel(), self.R * (u_flat - U_ref.ravel())[force]])
        # the friction pyramid of each stance foot (4 rows on its 3 forces) and the force box (1 row each)
        friction = self.friction
        m = stance.size
        fr_rows = np.repeat(np.arange(4 * m), 3)
        fr_cols = nx + (3 * np.repeat(np.arange(m), 4)[:, None] + np.arange(3)).ravel()
        Cin = sp.csc_matrix((np.concatenate([np.tile(friction.ravel(), m), np.ones(nu)]),
                             (np.concatenate([fr_rows, 4 * m + np.arange(nu)]),
                              np.concatenate([fr_cols, nx + np.arange(nu)]))), shape=(4 * m + nu, n_z))
        C_u = (u_flat.reshape(-1, 3)[stance] @ friction.T).ravel()    # C u of each stance foot
        l_in = np.concatenate([np.full(4 * m, -1e20), (lo - u_flat)[force]])
        u_in = np.concatenate([-C_u, (hi - u_flat)[force]])
        t2 = time.perf_counter()
        z, ok, status, iters = self._solve_sparse_qp(H, g, Aeq, defects.ravel(), Cin, l_in, u_in)
        if not ok and (self._budget_hit or time.perf_counter() >= self._deadline):
            self._budget_hit = True          # no time for the dense retry
        elif not ok:
            # ProxSuite can report a feasible QP infeasible (forces of zero meet every row): the
            # QP once more about the rollout of U (single shooting) with the dense solver on the
            # condensed form, counted
            self.ws.cold_retries += 1
            X = self.rollout(problem.x0, U, problem.feet)
            S = self.condense(X, U, problem.feet)
            Hc, gc, upper, box_lo, box_hi = self._condensed_qp(S, X, U, U_ref, lo, hi, swing, problem)
            self.ws.qp = None
            dU, ok, status, it = self._solve_qp(Hc, gc, upper, box_lo, box_hi)
            t3 = time.perf_counter()
            timings = {"model": (t1 - t0) * 1e3, "build": (t2 - t1) * 1e3, "solve": (t3 - t2) * 1e3}
            return dU, None, ok, status, iters + it, timings
        t3 = time.perf_counter()
        timings = {"model": (t1 - t0) * 1e3, "build": (t2 - t1) * 1e3, "solve": (t3 - t2) * 1e3}
        dU = dX = None
        if ok:
            dU = np.zeros(n * NU)
            dU[force] = z[nx:]
            dX = z[:nx]
        return dU, dX, ok, status, iters, timings

    def _solve_sparse_qp(self, H, g, A, b, C, lower, upper):
        """ProxSuite's sparse solver, cold (the SQP's linearisation point is the warm start)."""
        qp = ProxQP(H.shape[0], A.shape[0], C.shape[0], sparse=True, warm_start=False,
                    eps_abs=self.settings.qp_eps_abs, max_iter=self.settings.qp_max_iter)
        caps = self._iteration_caps()
        t0 = time.perf_counter()
        r = qp.solve(H, g, A, b, C, lower, upper, **caps)
        self._note_qp_time((time.perf_counter() - t0) * 1e3, r, caps)
        if self._budget_cut(caps, r):
            self._budget_hit = True
            if r.iterate is not None:       # its last iterate, made feasible in solve()
                self._inexact = True
                return r.iterate, True, (f"inexact: the time budget stopped the QP after {r.outer_iterations} "
                                         f"outer iterations"), r.iterations
        return r.x, r.ok, r.status, r.iterations

    # ---- the time budget ------------------------------------------------------------
    def _iteration_caps(self) -> dict:
        """The QP's iteration limits the rest of the budget allows at the median times per
        outer and per inner iteration of recent uncut QPs, at least 1 each and at most
        qp_max_iter outer ones; {} without a budget or a measurement (the settings' limits).
        The inner limit (ProxSuite's, per outer iteration) is the inner iterations the rest of
        the budget allows shared out over the outer iterations recent QPs took (median), not
        over the outer limit: a trotting QP takes about 7 outer iterations of one or two inner
        ones, a hard one (the robot far from its reference) 9-25 inner per outer, and a limit
        shared out over the outer limit cut ordinary QPs."""
        times = self.ws.qp_times
        if self._deadline == math.inf or not times:
            return {}
        per_outer, per_inner, outers = np.median(np.asarray(times), axis=0)
        remaining_ms = (self._deadline - time.perf_counter()) * 1e3
        outer = int(min(max(remaining_ms / per_outer, 1.0), self.settings.qp_max_iter))
        inner = remaining_ms / max(per_inner, 1e-6) / min(max(outers, 1.0), outer)
        return {"max_iter": outer, "max_iter_in": int(min(max(inner, 1.0), 1500))}

    def _budget_cut(self, caps: dict, result) -> bool:
        """Whether the budget's caps (under the settings' limits) stopped this QP."""
        binding = bool(caps) and (caps["max_iter"] < self.settings.qp_max_iter or caps["max_iter_in"] < 1500)
        return binding and not result.ok and result.status.endswith("MAX_ITER_REACHED")

    def _note_qp_time(self, ms: float, result, caps: dict) -> None:
        """With a budget: the times per outer and inner iteration (set-up included) of a QP no
        cap stopped, after the first update's (a process's first solve is several times slower)."""
        if self._deadline == math.inf or self.ws.solves == 0 or self._budget_cut(caps, result) \
                or result.outer_iterations <= 0:
            return
        times = self.ws.qp_times
        times.append((ms / result.outer_iterations, ms / max(result.iterations, 1), result.outer_iterations))
        del times[:-QP_TIME_SAMPLES]

    def _project(self, U, contacts, lo, hi) -> np.ndarray:
        """Forces an unfinished QP's iterate left near the feasible set, made feasible: zero on
        swinging feet, within the box, tangential forces within the pyramid (|f_t| <= mu f_z)."""
        mu = self.settings.mu
        F = np.clip(U.ravel(), lo, hi).reshape(-1, 4, 3)
        F[~contacts.astype(bool)] = 0.0
        limit = mu * np.maximum(F[:, :, 2], 0.0)
        F[:, :, 0] = np.clip(F[:, :, 0], -limit, limit)
        F[:, :, 1] = np.clip(F[:, :, 1], -limit, limit)
        return F.reshape(U.shape)

    def _check(self, p: MpcProblem) -> None:
        n = self.settings.nodes
        shapes = {"x0": (p.x0, (NX,)), "x_ref": (p.x_ref, (n + 1, NX)), "feet": (p.feet, (n, 4, 3)),
                  "contacts": (p.contacts, (n, 4))}
        for name, (value, shape) in shapes.items():
            if np.shape(value) != shape:
                raise ValueError(f"MPC problem {name} must have shape {shape}, got {np.shape(value)}")
            if name != "contacts" and not np.all(np.isfinite(value)):
                raise ValueError(f"MPC problem {name} is not finite")
