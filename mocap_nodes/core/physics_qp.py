"""Small dense QPs through casadi's ``conic`` interface, built once, solved many times.

The physics stage solves two small QPs per sub-step (GRF: 3 variables per loaded contact
point, pose: 41). To reach hundreds of frames per second the casadi problem is created once with
a fixed dense sparsity pattern, and its numerical inputs live in preallocated numpy
buffers bound to a ``casadi.FunctionBuffer`` (zero copy, no per-call argument conversion:
about 4x less overhead than a keyword call). The previous solution (primal and duals) is
fed back as the warm start (``x0``, ``lam_x0``, ``lam_a0``) of the next solve; solvers that
use it do, the others ignore it. qpOASES also hot-starts from its own last active set (a
slightly changed problem re-solves in 0 iterations instead of ~45, tested); casadi's daqp,
proxqp and osqp plugins report no iteration count, so their use of it is not observed here.

Problem form (casadi conic convention)::

    min_x  1/2 x^T H x + g^T x   s.t.  lba <= A x <= uba,  lbx <= x <= ubx

Success is judged by the solver's own status *and* by our own check that ``x`` is finite
and satisfies the bounds within ``feas_tol``, so a solver that returns a wrong answer with
a success flag is still caught. A failed solve raises inside casadi (``error_on_fail``), so
a successful one costs no ``stats()`` call; the status is read only on failure.
"""
from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError

#: Solver plugins of casadi's conic interface supported here (all ship with casadi 3.8).
QP_SOLVERS = ("daqp", "qpoases", "proxqp", "osqp")


def _solver_options(solver: str, tol: float) -> dict:
    """casadi conic options per plugin: silent, dense back end, tolerance ``tol``."""
    if solver == "daqp":
        return {"daqp": {"primal_tol": tol, "dual_tol": tol}}
    if solver == "qpoases":
        return {"printLevel": "none", "sparse": False, "schur": False}
    if solver == "proxqp":
        # eps_abs below proxqp's default 1e-5 makes its infeasibility test fire on feasible
        # problems (seen on the pose QP), so it stays at the default
        return {"proxqp": {"backend": "dense", "eps_abs": max(tol, 1e-5), "max_iter": 1000}}
    if solver == "osqp":
        # first-order method: tolerances tighter than ~1e-7 end in "solved inaccurate";
        # polishing is off because this osqp build prints a line on every polish attempt
        return {"osqp": {"verbose": False, "eps_abs": max(tol, 1e-7), "eps_rel": max(tol, 1e-7),
                         "polish": False, "max_iter": 20000},
                "warm_start_primal": True, "warm_start_dual": True}
    raise ParameterError(f"qp_solver: expected one of {QP_SOLVERS}, got {solver!r}")


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level stdout (qpOASES prints a licence banner when it is created)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # pytest capture, notebooks: nothing to do
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, fd)
        os.close(saved)


@dataclass
class QPResult:
    """Outcome of one solve: ``success`` and a short ``status`` text from the solver."""
    success: bool
    status: str


class DenseQP:
    """A dense QP with ``n`` variables and ``m`` linear rows, solved by ``solver``.

    Fill ``H`` (n, n, symmetric), ``g`` (n,), ``A`` (m, n), ``lba``/``uba`` (m,),
    ``lbx``/``ubx`` (n,) in place (they are views of the buffers casadi reads), call
    :meth:`solve`, read ``x`` (n,). ``inf`` bounds are allowed.
    """

    def __init__(self, n: int, m: int, solver: str = "daqp", tol: float = 1e-8,
                 feas_tol: float = 1e-5, name: str = "qp"):
        import casadi as ca
        if n < 1 or m < 0:
            raise ParameterError(f"DenseQP size: expected n >= 1, m >= 0, got n={n}, m={m}")
        self.n, self.m, self.solver = n, m, solver
        # first-order solvers (osqp, proxqp) meet bounds only to their (looser) tolerance
        self.feas_tol = float(feas_tol) if solver in ("daqp", "qpoases") else max(float(feas_tol), 1e-4)
        opts = _solver_options(solver, tol)
        # a failed solve raises (caught in solve()), so that a successful one needs no
        # stats() call (about a quarter of the per-solve overhead)
        opts["error_on_fail"] = True
        with _quiet_stdout():
            self._f = ca.conic(name, solver, {"h": ca.Sparsity.dense(n, n),
                                              "a": ca.Sparsity.dense(m, n)}, opts)
            self._buf, self._eval = self._f.buffer()
        # lower/upper bounds of x and A x share one array each, the solution and A x another,
        # so that the feasibility check is a handful of vector operations
        self._lb, self._ub, self._r = np.zeros(n + m), np.zeros(n + m), np.zeros(n + m)
        self._tmp = np.zeros((3, n + m))  # scratch of the feasibility check
        bufs = {"h": np.zeros(n * n), "g": np.zeros(n), "a": np.zeros(m * n),
                "lbx": self._lb[:n], "lba": self._lb[n:], "ubx": self._ub[:n], "uba": self._ub[n:],
                "x0": np.zeros(n), "lam_x0": np.zeros(n), "lam_a0": np.zeros(m)}
        self._in = bufs
        for i, k in enumerate(self._f.name_in()):
            if k in bufs:
                self._buf.set_arg(i, memoryview(bufs[k]))
        self._out = {}
        for i, k in enumerate(self._f.name_out()):
            self._out[k] = self._r[:n] if k == "x" else np.zeros(self._f.nnz_out(i))
            self._buf.set_res(i, memoryview(self._out[k]))
        self.H = bufs["h"].reshape((n, n), order="F")
        self.A = bufs["a"].reshape((m, n), order="F")
        self.g, self.lba, self.uba = bufs["g"], bufs["lba"], bufs["uba"]
        self.lbx, self.ubx = bufs["lbx"], bufs["ubx"]
        self._lb[:] = -np.inf
        self._ub[:] = np.inf
        self.x = self._r[:n]
        self._ax = self._r[n:]
        self._lam_x, self._lam_a = self._out.get("lam_x"), self._out.get("lam_a")
        self._first = True

    def reset_warm_start(self) -> None:
        """Forget the previous solution (after a re-initialisation)."""
        self._in["x0"][:] = 0.0
        self._in["lam_x0"][:] = 0.0
        self._in["lam_a0"][:] = 0.0

    def solve(self) -> QPResult:
        """Solve with the current buffers; on success the solution becomes the next warm start."""
        try:
            if self._first:  # qpOASES prints its banner on the first evaluation too
                with _quiet_stdout():
                    self._eval()
                self._first = False
            else:
                self._eval()
        except RuntimeError as exc:  # failed solves, ill-posed bounds (lb > ub), plugin errors
            try:
                stats = self._buf.stats()
            except RuntimeError:  # a first evaluation that failed casadi's input checks has none
                stats = {}
            if "process failed" in str(exc) and not stats.get("success", True):
                return QPResult(False, self._status(stats) or "failed")  # the solver's verdict
            return QPResult(False, f"exception: {(str(exc).splitlines() or [''])[-1][:200]}")
        r, t = self._r, self._tmp
        np.matmul(self.A, self.x, out=self._ax)
        # bound violation beyond feas_tol (1 + |r|); fast path: within feas_tol outright
        np.subtract(self._lb, r, out=t[1])
        np.subtract(r, self._ub, out=t[2])
        np.maximum(t[1], t[2], out=t[1])
        viol = t[1].max() - self.feas_tol
        if not viol <= 0.0:
            np.abs(r, out=t[0])
            t[0] *= self.feas_tol
            t[0] += self.feas_tol
            t[1] -= t[0]
            viol = t[1].max()
        if not viol <= 0.0:  # also NaN / inf solutions
            if not np.all(np.isfinite(r)):
                return QPResult(False, "non-finite solution")
            return QPResult(False, f"constraint violation {viol:.3g}")
        self._in["x0"][:] = self.x
        if self._lam_x is not None:
            self._in["lam_x0"][:] = self._lam_x
        if self._lam_a is not None:
            self._in["lam_a0"][:] = self._lam_a
        return QPResult(True, "ok")

    def solver_stats(self) -> dict:
        """The solver's statistics of the last solve (casadi ``stats()``: return status,
        ``iter_count`` where the plugin reports it, timings); costs a call, so not per solve."""
        return dict(self._buf.stats())

    @staticmethod
    def _status(stats: dict) -> str:
        return str(stats.get("return_status", stats.get("unified_return_status", "")))
