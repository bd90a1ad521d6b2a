"""
ε-SVR with the spline kernel (12) of Zheng, Su & Müller.

Kernel, QP solvers, fast predictor, model file. ROS-free: numpy, scipy, clarabel, osqp.

The kernel and the velocity offset
----------------------------------
The paper's kernel (12), ``k(x, y) = 1 + x·y + ½·x·y·min(x, y) − ⅙·min(x, y)³``, is Gunn's spline
kernel: for x, y ≥ 0 it equals ``1 + x·y + ∫₀^∞ (x−t)₊ (y−t)₊ dt`` and is positive semi-definite.
On raw velocities of both signs it is *not* (on [−1.2, 1.2] its Gram matrix has an eigenvalue near
−0.36, so the dual (11) is not convex).  Velocities are therefore mapped into [0, ∞) by an offset:
``s = v + offset_``.  By default ``offset_ = −min(v_train)``, so the slowest training velocity maps
to s = 0; a given ``offset`` must map every training velocity to s ≥ 0.  For s < 0 (a velocity
below the training range) the kernel is continued by its integral form (``1 + x·y``, PSD), which
is what the fitted function does there anyway: it is linear.

The function class and the sparse primal
----------------------------------------
The kernel's RKHS consists of ``f(s) = b + w₁·s + g(s)`` with ``g(0) = g'(0) = 0`` and
``‖f‖² = w₁² + ∫₀^∞ g''(t)² dt`` (the constant of the kernel is absorbed by the free b of (9)).
``g`` is an integrated Wiener process: with the states ``x_j = (g(z_j), g'(z_j))`` at the sorted
distinct knots ``0 = z_0 < z_1 < … < z_m`` the norm is ``Σ_j r_jᵀ Q(Δ_j)⁻¹ r_j`` with
``r_j = x_j − F(Δ_j)·x_{j−1}``, ``F = [[1, Δ], [0, 1]]``, ``Q = [[Δ³/3, Δ²/2], [Δ²/2, Δ]]``.
``Q(Δ)⁻¹`` grows like 12/Δ³ (Δ can be 1e-8 in a 1 kHz log), so the increments are whitened:
``r_j = L_j e_j`` with ``Q = L Lᵀ`` as equality constraints and the cost ``½·(w₁² + Σ|e_j|²)``.
With one slack ``t_i ≥ 0`` per sample (``|f(s_i) − y_i| ≤ ε + t_i``) the primal (9) is a QP with
O(l) non-zeros; it is solved by Clarabel (interior point).  The un-whitened form fails
(Clarabel: "InsufficientProgress" at 1,000 samples, "NumericalError" at 20,000), OSQP on the
whitened form is accurate at 300 samples but slow and "solved inaccurate" at 1,000 — see
``bench/bench_svr.py`` and the README.  Its result does not depend on rayon's thread count: with
RAYON_NUM_THREADS = 1, 2, 4, 8 the objective and multipliers were bitwise identical at 300, 20,000
and 100,000 samples (``bench/bench_svr.py --threads``), so it keeps rayon's default pool.

The dual coefficients ``β_i = α*_i − α_i`` of (11) are the multipliers of the two tube rows, so
``dual_coef_``, ``support_vectors_`` and b̄ of (13) come from the primal solve.  Between knots the
solution is the cubic Hermite interpolant of its knot values and slopes, beyond the outer knots it
is linear: the prediction is a bisection plus a cubic, O(log n) for any model size.

``solver="dense"`` solves the dense dual (11) itself (l² kernel entries; fine up to ~1,000
samples) with OSQP, the design card's solver, as the reference.  It uses the variables
(β, α) with α* = β + α, which is (11) exactly but has a quarter of the Hessian non-zeros.
With ``backend="clarabel"`` it factors on one thread (``max_threads = 1``): with rayon's default
pool the dense KKT system's result depended on the thread count from about 700 samples on
(1,000 samples of the bench, RAYON_NUM_THREADS = 1, 2, 4, 8: objectives 1.5e-9 relative apart,
β 1.3e-4 of max|β|); on one thread it is bitwise identical and, on 2 CPUs, no slower (2.5-3.0 s).
"""
from __future__ import annotations

from bisect import bisect_right
import json
import math
from pathlib import Path
import time

import clarabel
import numpy as np
import osqp
import scipy.sparse as sp

from .files import read_json_document, write_atomically

__all__ = ["spline_kernel", "SplineSVR", "ModelFileError", "FORMAT_NAME", "FORMAT_VERSION"]

FORMAT_NAME = "svm_friction_ros.spline_svr"
FORMAT_VERSION = 1

SOLVERS = ("sparse", "dense")
BACKENDS = ("clarabel", "osqp")
DEFAULT_BACKEND = {"sparse": "clarabel", "dense": "osqp"}
REFINE_MAX_ITER = 2
TUBE_EDGE = 0.01
"""A residual within this fraction of ε of the tube's edge counts as on the tube: two solvers at
their default tolerances agree on the support vectors of 300 samples at 1 %, not at 0.1 %."""
DEFAULT_TOL = {"sparse": {"clarabel": 1e-9, "osqp": 1e-8},
               "dense": {"clarabel": 1e-8, "osqp": 1e-6}}   # 1e-9: "InsufficientProgress"


class ModelFileError(ValueError):
    """
    A bad model file.

    One that is missing, unreadable, corrupt, of another format or version, or inconsistent.  The
    message names the file and the problem.
    """


# ----------------------------------------------------------------------------------------------
# kernel

def spline_kernel(a, b=None, *, negative: str = "extend") -> np.ndarray:
    """
    Gram matrix ``K[i, j] = k(a_i, b_j)`` of the spline kernel (12).

    For inputs ≥ 0 this is (12) exactly, ``1 + x·y + ½·x·y·min − ⅙·min³``, which equals
    ``1 + x·y + ∫₀^∞ (x−t)₊(y−t)₊ dt`` and is positive semi-definite.  ``negative`` says what to do
    with inputs < 0:

    - ``"extend"`` (default): the integral form, i.e. the PSD extension (``1 + x·y`` when either
      input is ≤ 0);
    - ``"literal"``: the formula (12) as printed, indefinite on inputs of both signs;
    - ``"raise"``: ``ValueError``.
    """
    a = np.asarray(a, dtype=float).reshape(-1)
    b = a if b is None else np.asarray(b, dtype=float).reshape(-1)
    if negative not in ("extend", "literal", "raise"):
        raise ValueError(f"negative must be 'extend', 'literal' or 'raise', not {negative!r}")
    if negative == "raise" and (np.any(a < 0) or np.any(b < 0)):
        raise ValueError("spline_kernel: inputs must be >= 0 (shift velocities by an offset)")
    x = a[:, None]
    y = b[None, :]
    m = np.minimum(x, y)
    if negative == "extend":
        m = np.maximum(m, 0.0)
    return 1.0 + x * y + 0.5 * x * y * m - m ** 3 / 6.0


def _representer(knots, weights, s):
    """
    ``h(s) = Σ_j w_j k(z_j, s)`` and ``h'(s)`` for sorted knots ``z_j ≥ 0`` (the PSD kernel).

    In O((n + len(s)) log n) by prefix sums — the paper's form (14) without an l × l matrix.
    """
    z = np.asarray(knots, float)
    w = np.asarray(weights, float)
    s = np.asarray(s, float)
    # prefix sums over knots with z_j <= s: W0, W1, W2, W3 = Σ w z^p
    c = [np.concatenate([[0.0], np.cumsum(w * z ** p)]) for p in range(4)]
    tot = [ci[-1] for ci in c]
    k = np.searchsorted(z, s, side="right")          # number of knots <= s
    lo = [ci[k] for ci in c]
    hi = [t - l_ for t, l_ in zip(tot, lo)]
    sp_ = np.maximum(s, 0.0)
    # G(a, s) = s a²/2 − a³/6 (a <= s), a s²/2 − s³/6 (a > s); 0 for s <= 0
    h = (tot[0] + s * tot[1] + 0.5 * sp_ * lo[2] - lo[3] / 6.0
         + 0.5 * sp_ ** 2 * hi[1] - sp_ ** 3 / 6.0 * hi[0])
    dh = tot[1] + np.where(s > 0, 0.5 * lo[2] + sp_ * hi[1] - 0.5 * sp_ ** 2 * hi[0], 0.0)
    return h, dh


# ----------------------------------------------------------------------------------------------
# QP back ends: min ½xᵀPx + qᵀx  s.t.  lo <= A x <= up   (OSQP's form; multipliers y in its
# sign convention, Px + q + Aᵀy = 0, y > 0 where the upper bound is active)

def _qp(P, q, A, lo, up, backend, tol, max_iter, max_threads=0):
    """max_threads: Clarabel's thread limit for its direct solver, 0 = rayon's pool."""
    P = sp.triu(sp.csc_matrix(P)).tocsc()
    A = sp.csc_matrix(A)
    if backend == "osqp":
        solver = osqp.OSQP()
        solver.setup(P, q, A, lo, up, eps_abs=tol, eps_rel=tol, polishing=True, verbose=False,
                     max_iter=max_iter, scaled_termination=False)
        r = solver.solve(raise_error=False)
        status = str(r.info.status)
        ok = status in ("solved", "solved inaccurate")
        return {"x": np.asarray(r.x, float), "y": np.asarray(r.y, float), "status": status,
                "n_iter": int(r.info.iter), "ok": ok, "exact": status == "solved",
                "obj": float(r.info.obj_val)}
    if backend == "clarabel":
        A = A.tocsr()
        eq = np.isfinite(lo) & np.isfinite(up) & (lo == up)
        has_up = np.isfinite(up) & ~eq
        has_lo = np.isfinite(lo) & ~eq
        ieq, iup, ilo = np.flatnonzero(eq), np.flatnonzero(has_up), np.flatnonzero(has_lo)
        Ac = sp.vstack([A[ieq], A[iup], -A[ilo]]).tocsc()
        bc = np.concatenate([up[ieq], up[iup], -lo[ilo]])
        cones = []
        if len(ieq):
            cones.append(clarabel.ZeroConeT(len(ieq)))
        if len(iup) + len(ilo):
            cones.append(clarabel.NonnegativeConeT(len(iup) + len(ilo)))
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.tol_gap_abs = tol
        st.tol_gap_rel = tol
        st.tol_feas = tol
        st.max_iter = max_iter
        # Iterative refinement of the KKT solves stays on, capped at 2 steps (default 10).
        # Measured on the sparse primal, 100,000 samples: 19.6 s CPU with 10, 16.0 s with 2,
        # with the same optimum and multipliers (|b − b̄| 3.2e-4 vs 3.3e-4); 1 step gives 14.5 s
        # but 4x worse multipliers, none (20,000 samples) halves the time but 15x worse ones —
        # and the multipliers are dual_coef_, b̄ of (13) and the form (14).
        st.iterative_refinement_max_iter = REFINE_MAX_ITER
        # faer's multithreaded sparse LDLᵀ instead of the default QDLDL: measured in one run,
        # 100,000 samples 18.5 s against 20.7 s wall (15.3 / 16.2 s CPU), 20,000 samples 2.5 s
        # against 2.9 s, objectives equal to 1e-11 relative.
        st.direct_solve_method = "faer"
        st.max_threads = max_threads
        sol = clarabel.DefaultSolver(P, q, Ac, bc, cones, st).solve()
        z = np.asarray(sol.z, float)
        y = np.zeros(A.shape[0])
        n1, n2 = len(ieq), len(ieq) + len(iup)
        y[ieq] = z[:n1]
        y[iup] += z[n1:n2]
        y[ilo] -= z[n2:]
        status = str(sol.status)
        return {"x": np.asarray(sol.x, float), "y": y, "status": status,
                "n_iter": int(sol.iterations),
                "ok": status in ("Solved", "AlmostSolved"), "exact": status == "Solved",
                "obj": float(sol.obj_val)}
    raise ValueError(f"backend must be one of {BACKENDS}, not {backend!r}")


def _whitening(delta):
    """Cholesky factor L of Q(Δ) = [[Δ³/3, Δ²/2], [Δ²/2, Δ]] (lower): entries l11, l21, l22."""
    r = np.sqrt(delta)
    return r * delta / math.sqrt(3.0), r * (math.sqrt(3.0) / 2.0), r / 2.0


def _solve_sparse(knots, inv, y, C, eps, backend, tol, max_iter):
    """
    Primal (9) in the state-space form.

    knots[0] == 0 with state fixed at 0; inv maps samples to knots.  Returns b, w1, knot values g
    and slopes dg (incl. knot 0), α, α*, status.
    """
    m = len(knots) - 1
    n = len(y)
    delta = np.diff(knots)
    l11, l21, l22 = _whitening(delta)
    # variable layout: b | w1 | g_1..g_m | d_1..d_m | e1_1..e1_m | e2_1..e2_m | t_1..t_n
    ig = 2 + np.arange(m)
    idg = ig + m
    ie1 = idg + m
    ie2 = ie1 + m
    it = 2 + 4 * m + np.arange(n)
    nv = 2 + 4 * m + n
    j = np.arange(m)
    k = np.arange(1, m)                          # intervals whose left knot is a variable knot
    one_m, one_k = np.ones(m), np.ones(len(k))
    # rows 0..m-1:  g_j − g_{j−1} − Δ_j d_{j−1} − l11 e1_j = 0
    # rows m..2m-1: d_j − d_{j−1} − l21 e1_j − l22 e2_j = 0
    rows = [j, j, k, k, m + j, m + j, m + j, m + k]
    cols = [ig, ie1, ig[k - 1], idg[k - 1], idg, ie1, ie2, idg[k - 1]]
    vals = [one_m, -l11, -one_k, -delta[k], one_m, -l21, -l22, -one_k]
    # per sample i at knot c = inv[i]: f = b + w1 z_c + g_c
    i = np.arange(n)
    var = inv > 0
    base = 2 * m
    for off in (0, n):                           # row A: f − t <= y + ε ; row B: f + t >= y − ε
        sign = -1.0 if off == 0 else 1.0
        rows += [base + off + i, base + off + i, base + off + i[var], base + off + i]
        cols += [np.zeros(n, int), np.ones(n, int), ig[inv[var] - 1], it]
        vals += [np.ones(n), knots[inv], np.ones(int(var.sum())), sign * np.ones(n)]
    rows.append(base + 2 * n + i)                # row T: t >= 0
    cols.append(it)
    vals.append(np.ones(n))
    A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(2 * m + 3 * n, nv))
    inf = np.full(n, np.inf)
    lo = np.concatenate([np.zeros(2 * m), -inf, y - eps, np.zeros(n)])
    up = np.concatenate([np.zeros(2 * m), y + eps, inf, inf])
    pdiag = np.zeros(nv)
    pdiag[1] = 1.0
    pdiag[ie1] = 1.0
    pdiag[ie2] = 1.0
    q = np.zeros(nv)
    q[it] = C
    r = _qp(sp.diags(pdiag), q, A, lo, up, backend, tol, max_iter)
    x, yd = r["x"], r["y"]
    alpha = np.maximum(yd[base:base + n], 0.0)          # multiplier of row A (upper side active)
    alpha_star = np.maximum(-yd[base + n:base + 2 * n], 0.0)
    t = np.maximum(x[it], 0.0)
    objective = 0.5 * (x[1] ** 2 + np.sum(x[ie1] ** 2) + np.sum(x[ie2] ** 2)) + C * np.sum(t)
    g = np.concatenate([[0.0], x[ig]])
    dg = np.concatenate([[0.0], x[idg]])
    return dict(b=float(x[0]), w1=float(x[1]), g=g, dg=dg, alpha=alpha, alpha_star=alpha_star,
                objective=float(objective),
                **{k_: r[k_] for k_ in ("status", "n_iter", "ok", "exact")})


def _solve_dense(z, y, C, eps, backend, tol, max_iter):
    """Return the dense dual (11) with variables (β, α), α* = β + α."""
    n = len(y)
    K = spline_kernel(z, z)
    P = sp.block_diag([sp.csc_matrix(K), sp.csc_matrix((n, n))]).tocsc()
    q = np.concatenate([eps - y, np.full(n, 2.0 * eps)])
    eye = sp.eye(n, format="csc")
    A = sp.vstack([sp.hstack([sp.csc_matrix(np.ones((1, n))), sp.csc_matrix((1, n))]),
                   sp.hstack([sp.csc_matrix((n, n)), eye]),
                   sp.hstack([eye, eye])]).tocsc()
    lo = np.concatenate([[0.0], np.zeros(2 * n)])
    up = np.concatenate([[0.0], np.full(2 * n, C)])
    # one thread: deterministic (faer's multithreaded supernodal LDLᵀ of this dense system
    # varies with the thread count, see the module docstring)
    r = _qp(P, q, A, lo, up, backend, tol, max_iter, max_threads=1)
    beta, alpha = r["x"][:n], r["x"][n:]
    alpha = np.clip(alpha, 0.0, C)
    alpha_star = np.clip(beta + alpha, 0.0, C)
    beta = alpha_star - alpha
    # the solver's optimum of (11), at its own iterate (ADMM iterates violate the bounds by about
    # tol·C, which hardly moves the objective but does move the recovered function)
    return dict(alpha=alpha, alpha_star=alpha_star, Kbeta=K @ beta, dual_objective=r["obj"],
                **{k_: r[k_] for k_ in ("status", "n_iter", "ok", "exact")})


# ----------------------------------------------------------------------------------------------
# the estimator

def _as_1d(X, name):
    a = np.asarray(X, dtype=float)
    if a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D (or one column), got shape {np.shape(X)}")
    return a


class SplineSVR:
    """
    ε-SVR (9)/(11) with the spline kernel (12), scikit-learn style.

    Parameters
    ----------
    C, epsilon : the paper's trade-off and tube half-width (defaults 1e5, 1e-4).
    offset : velocity offset, ``s = v + offset``; None = ``−min(v_train)``.
    solver : ``"sparse"`` — the primal (9) in integrated-Wiener-process state variables, O(l);
        ``"dense"`` — the dense dual (11), O(l²) memory, a reference for up to ~1,000 samples.
    backend : QP solver, ``"clarabel"`` or ``"osqp"``; None = Clarabel for sparse, OSQP for dense.
    tol : solver tolerance (gap/feasibility for Clarabel, eps_abs = eps_rel for OSQP);
        None = 1e-9 (Clarabel) and 1e-8 (OSQP) on the sparse form; 1e-8 (Clarabel) and 1e-6
        (OSQP) on the dense dual (enough for its optimum to 1e-7 relative; its β, and so its
        function, stay rough).
    max_iter : solver iteration limit; None = 200 (Clarabel) or 100,000 (OSQP).

    Learned attributes
    ------------------
    offset_, intercept_ (b̄ of (13)), primal_intercept_ (b of the primal optimum; the predictor
    uses it, |b − b̄| ~ 1e-8), linear_coef_ (w₁), knots_ (shifted, sorted, distinct),
    knot_values_ / knot_slopes_ (f and f' at the knots), support_ (sample indices),
    support_vectors_ (velocities), dual_coef_ (α* − α of the support vectors), objective_
    (primal (9) value ½‖w‖² + C·Σ(ξ + ξ*)), dual_objective_ (value of (11), = −objective_ at the
    optimum), fit_time_ (s), n_iter_, status_ (the QP solver's), n_samples_, max_abs_residual_,
    n_on_tube_ (samples on or outside the ε-tube: the support vectors of the exact optimum).

    An interior-point solution leaves every multiplier non-zero (inside the tube ~1e-9·C, growing
    towards the tube's edge), so support_ covers all samples and (14) needs them all; how many
    samples the fit really rests on is n_on_tube_: |f(x_i) − y_i| ≥ (1 − TUBE_EDGE)·ε.

    """

    def __init__(self, C: float = 1e5, epsilon: float = 1e-4, offset: float | None = None,
                 solver: str = "sparse", backend: str | None = None, tol: float | None = None,
                 max_iter: int | None = None):
        self.C = C
        self.epsilon = epsilon
        self.offset = offset
        self.solver = solver
        self.backend = backend
        self.tol = tol
        self.max_iter = max_iter

    # -- sklearn plumbing
    def get_params(self, deep=True):
        return {"C": self.C, "epsilon": self.epsilon, "offset": self.offset, "solver": self.solver,
                "backend": self.backend, "tol": self.tol, "max_iter": self.max_iter}

    def set_params(self, **params):
        for key, value in params.items():
            if key not in self.get_params():
                raise ValueError(f"unknown parameter {key!r}")
            setattr(self, key, value)
        return self

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"SplineSVR({args})"

    # -- fit
    def fit(self, X, y):
        """Fit on velocities X (1-D or one column) and friction values y; returns self."""
        started = time.perf_counter()
        v = _as_1d(X, "X")
        y = _as_1d(y, "y")
        if len(v) != len(y):
            raise ValueError(f"X and y have different lengths ({len(v)} and {len(y)})")
        if len(v) < 2:
            raise ValueError("need at least 2 samples")
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(y))):
            raise ValueError("X and y must be finite")
        C, eps = float(self.C), float(self.epsilon)
        if not (C > 0 and math.isfinite(C)):
            raise ValueError(f"C must be positive and finite, got {self.C!r}")
        if not (eps >= 0 and math.isfinite(eps)):
            raise ValueError(f"epsilon must be >= 0 and finite, got {self.epsilon!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, not {self.solver!r}")
        backend = self.backend or DEFAULT_BACKEND[self.solver]
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, not {backend!r}")
        max_iter = self.max_iter or (200 if backend == "clarabel" else 200_000)
        tol = float(self.tol if self.tol is not None else DEFAULT_TOL[self.solver][backend])
        offset = -float(v.min()) if self.offset is None else float(self.offset)
        if not math.isfinite(offset):
            raise ValueError(f"offset must be finite, got {self.offset!r}")
        s = v + offset
        if np.any(s < 0):
            raise ValueError(f"offset {offset!r} maps velocities below {-offset!r} to negative "
                             "kernel inputs, where (12) is not positive semi-definite")
        # distinct knots; knot 0 (state fixed at g = g' = 0) is always the first one
        knots, inv = np.unique(s, return_inverse=True)
        inv = inv.reshape(-1)
        if knots[0] > 0.0:
            knots = np.concatenate([[0.0], knots])
            inv = inv + 1
        if len(knots) < 2:
            raise ValueError("need at least two distinct velocities (or an offset that maps "
                             "the one velocity above 0)")

        if self.solver == "sparse":
            r = _solve_sparse(knots, inv, y, C, eps, backend, tol, max_iter)
        else:
            r = _solve_dense(s, y, C, eps, backend, tol, max_iter)
        if not r["ok"]:
            raise RuntimeError(f"SplineSVR: the {backend} solver failed ({r['status']})")
        alpha, alpha_star = r["alpha"], r["alpha_star"]
        beta = alpha_star - alpha
        # aggregate β per knot; h = Σ β k(., s) at the knots (the (14) sum without b̄)
        beta_knot = np.bincount(inv, weights=beta, minlength=len(knots))
        h_knot, dh_knot = _representer(knots, beta_knot, knots)
        h = h_knot[inv] if self.solver == "sparse" else r["Kbeta"]
        # b̄ of (13): mean over the free support vectors (0 < α < C or 0 < α* < C)
        free_tol = 1e-6 * C
        up_free = (alpha > free_tol) & (alpha < C - free_tol)
        lo_free = (alpha_star > free_tol) & (alpha_star < C - free_tol)
        b_i = np.concatenate([y[up_free] + eps - h[up_free], y[lo_free] - eps - h[lo_free]])
        if len(b_i):
            intercept = float(np.mean(b_i))
        else:  # no free SV: b lies between the KKT bounds; take their midpoint (libsvm's rule)
            lo_b = np.concatenate([(y - eps - h)[alpha < C - free_tol], [-np.inf]]).max()
            hi_b = np.concatenate([(y + eps - h)[alpha_star < C - free_tol], [np.inf]]).min()
            intercept = float(0.5 * (lo_b + hi_b)) if np.isfinite(lo_b + hi_b) else \
                float(np.mean(y - h))
        if self.solver == "sparse":
            # the primal optimum itself: f = b + w1 s + g(s).  b̄ of (13) agrees with the
            # primal b to ~1e-8; but C·(b − b̄)·(samples outside the tube) is visible in the
            # objective, so the predictor keeps the optimum's own b.
            w1 = r["w1"]
            self.primal_intercept_ = r["b"]
            values = r["b"] + w1 * knots + r["g"]
            slopes = w1 + r["dg"]
            objective = r["objective"]
            dual_obj = float(0.5 * beta_knot @ h_knot - beta @ y + eps
                             * np.sum(alpha + alpha_star))
        else:
            w1 = float(np.sum(beta * s))
            values = intercept + h_knot                 # (14) at the knots
            slopes = dh_knot
            objective = -r["dual_objective"]
            dual_obj = r["dual_objective"]
            self.primal_intercept_ = intercept
        support = np.flatnonzero(beta != 0.0)

        self.offset_ = offset
        self.intercept_ = intercept
        self.linear_coef_ = float(w1)
        self.knots_ = knots
        self.knot_values_ = np.asarray(values, float)
        self.knot_slopes_ = np.asarray(slopes, float)
        self.support_ = support
        self.support_vectors_ = v[support].copy()
        self.dual_coef_ = beta[support].copy()
        self.objective_ = float(objective)
        self.dual_objective_ = float(dual_obj)
        self.status_ = r["status"]
        self.n_iter_ = r["n_iter"]
        self.solver_ = f"{self.solver}/{backend}"
        self.n_samples_ = int(len(v))
        self.velocity_range_ = (float(v.min()), float(v.max()))
        self._build_fast_path()
        residual = np.abs(self.predict(v) - y)
        self.max_abs_residual_ = float(residual.max())
        self.n_on_tube_ = int(np.count_nonzero(residual >= (1.0 - TUBE_EDGE) * eps))
        self.fit_time_ = time.perf_counter() - started
        return self

    # -- prediction
    def _build_fast_path(self):
        z, F, D = self.knots_, self.knot_values_, self.knot_slopes_
        dz = np.diff(z)
        S = np.diff(F) / dz
        c2 = (3.0 * S - 2.0 * D[:-1] - D[1:]) / dz
        c3 = (D[:-1] + D[1:] - 2.0 * S) / dz ** 2
        self._coef = np.stack([F[:-1], D[:-1], c2, c3])           # (4, n−1) for predict()
        # pure-Python lists for predict_one: no numpy objects on the 1 kHz path
        self._k = z.tolist()
        self._c = list(zip(F[:-1].tolist(), D[:-1].tolist(), c2.tolist(), c3.tolist()))
        self._n_int = len(self._c)
        self._first = (float(z[0]), float(F[0]), float(D[0]))
        self._last = (float(z[-1]), float(F[-1]), float(D[-1]))
        self._off = float(self.offset_)

    def _check_fitted(self):
        if not hasattr(self, "knots_"):
            raise RuntimeError("SplineSVR is not fitted (call fit or load)")

    def predict(self, X) -> np.ndarray:
        """f̂(v) for an array of velocities (vectorised form of ``predict_one``)."""
        self._check_fitted()
        s = _as_1d(X, "X") + self.offset_
        z, F, D = self.knots_, self.knot_values_, self.knot_slopes_
        i = np.clip(np.searchsorted(z, s, side="right") - 1, 0, len(z) - 2)
        t = s - z[i]
        c0, c1, c2, c3 = self._coef[:, i]
        out = ((c3 * t + c2) * t + c1) * t + c0
        left = s < z[0]
        out[left] = F[0] + D[0] * (s[left] - z[0])
        right = s >= z[-1]
        out[right] = F[-1] + D[-1] * (s[right] - z[-1])
        return out

    def predict_one(self, v: float) -> float:
        """
        f̂(v) for one velocity: a bisection in the knots and a cubic.

        O(log n), plain Python floats (about a microsecond).
        """
        s = float(v) + self._off
        i = bisect_right(self._k, s) - 1
        if 0 <= i < self._n_int:
            a, b, c, d = self._c[i]
            t = s - self._k[i]
            return ((d * t + c) * t + b) * t + a
        z, f, slope = self._first if i < 0 else self._last
        return f + slope * (s - z)

    def decision_function_paper(self, X) -> np.ndarray:
        """
        Return the paper's form (14) over the support vectors — a reference for ``predict``.

        ``Σ_i (α*_i − α_i) k(x_i, x) + b̄`` (kernel (12) on shifted inputs, PSD extension below 0).
        """
        self._check_fitted()
        s = _as_1d(X, "X") + self.offset_
        zs = self.support_vectors_ + self.offset_
        order = np.argsort(zs, kind="stable")
        h, _ = _representer(zs[order], self.dual_coef_[order], s)
        return h + self.intercept_

    # -- model file
    def to_dict(self) -> dict:
        """Return the model as plain JSON-able data (the model file's content)."""
        self._check_fitted()
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "description": ("epsilon-SVR with the spline kernel (12) of Zheng, Su & Mueller. "
                            "f(v) at s = v + offset: cubic Hermite interpolation of "
                            "spline.values/spline.slopes between spline.knots (s, strictly "
                            "increasing), linear beyond the first and last knot. "
                            "Equivalently (14): sum(dual_coef * k(support_vectors + offset, s)) "
                            "+ intercept."),
            "hyperparameters": {"C": float(self.C), "epsilon": float(self.epsilon),
                                "offset": None if self.offset is None else float(self.offset),
                                "solver": self.solver, "backend": self.backend,
                                "tol": None if self.tol is None else float(self.tol)},
            "offset": self.offset_,
            "intercept": self.intercept_,
            "linear_coef": self.linear_coef_,
            "spline": {"knots": self.knots_.tolist(), "values": self.knot_values_.tolist(),
                       "slopes": self.knot_slopes_.tolist()},
            "support_vectors": self.support_vectors_.tolist(),
            "dual_coef": self.dual_coef_.tolist(),
            "training": {"n_samples": self.n_samples_, "n_knots": int(len(self.knots_)),
                         "n_support": int(len(self.support_vectors_)),
                         "n_on_tube": self.n_on_tube_,
                         "velocity_range": list(self.velocity_range_),
                         "objective": self.objective_, "dual_objective": self.dual_objective_,
                         "max_abs_residual": self.max_abs_residual_,
                         "solver": self.solver_, "status": self.status_,
                         "n_iter": self.n_iter_, "fit_time_s": self.fit_time_},
        }

    def save(self, path, overwrite: bool = False) -> Path:
        """
        Write the model file (JSON, UTF-8).

        Refuses to replace an existing file unless ``overwrite``; the file appears complete or not
        at all (written aside, then renamed).
        """
        text = json.dumps(self.to_dict(), indent=1, allow_nan=False)
        return write_atomically(path, text + "\n", overwrite)

    @classmethod
    def load(cls, path) -> "SplineSVR":
        """Read and validate a model file; ``ModelFileError`` names the file and the problem."""
        path = Path(path)

        def bad(problem):
            return ModelFileError(f"{path}: {problem}")

        doc = read_json_document(path, bad)
        return cls._from_dict(doc, bad)

    @classmethod
    def _from_dict(cls, doc, bad):
        if not isinstance(doc, dict):
            raise bad("not a model file (top level is not a JSON object)")
        fmt = doc.get("format")
        if fmt != FORMAT_NAME:
            raise bad(f"wrong format {fmt!r} (expected {FORMAT_NAME!r})")
        version = doc.get("version")
        if not isinstance(version, int) or isinstance(version, bool):
            raise bad(f"version must be an integer, got {version!r}")
        if version != FORMAT_VERSION:
            raise bad(f"unsupported version {version} (this code reads version {FORMAT_VERSION})")

        def field(obj, key, where=""):
            if not isinstance(obj, dict) or key not in obj:
                raise bad(f"missing field '{where}{key}'")
            return obj[key]

        def number(obj, key, where="", positive=False, nonneg=False, optional=False):
            value = field(obj, key, where)
            if value is None and optional:
                return None
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise bad(f"field '{where}{key}' must be a finite number, got {value!r}")
            if positive and not value > 0:
                raise bad(f"field '{where}{key}' must be > 0, got {value!r}")
            if nonneg and not value >= 0:
                raise bad(f"field '{where}{key}' must be >= 0, got {value!r}")
            return float(value)

        def array(obj, key, where=""):
            value = field(obj, key, where)
            if not isinstance(value, list) or not all(
                    isinstance(e, (int, float)) and not isinstance(e, bool) for e in value):
                raise bad(f"field '{where}{key}' must be a list of numbers")
            a = np.asarray(value, dtype=float).reshape(-1)
            if not np.all(np.isfinite(a)):
                raise bad(f"field '{where}{key}' holds non-finite values")
            return a

        hp = field(doc, "hyperparameters")
        C = number(hp, "C", "hyperparameters.", positive=True)
        epsilon = number(hp, "epsilon", "hyperparameters.", nonneg=True)
        given_offset = number(hp, "offset", "hyperparameters.", optional=True)
        solver = field(hp, "solver", "hyperparameters.")
        if solver not in SOLVERS:
            raise bad(f"field 'hyperparameters.solver' must be one of {SOLVERS}, got {solver!r}")
        backend = hp.get("backend")
        if backend is not None and backend not in BACKENDS:
            raise bad(f"field 'hyperparameters.backend' must be one of {BACKENDS} or null, "
                      f"got {backend!r}")
        tol = number(hp, "tol", "hyperparameters.", positive=True, optional=True) \
            if "tol" in hp else None
        offset = number(doc, "offset")
        intercept = number(doc, "intercept")
        linear = number(doc, "linear_coef")
        spline = field(doc, "spline")
        knots = array(spline, "knots", "spline.")
        values = array(spline, "values", "spline.")
        slopes = array(spline, "slopes", "spline.")
        if len(knots) < 2:
            raise bad(f"spline has {len(knots)} knots, needs at least 2")
        if not (len(values) == len(slopes) == len(knots)):
            raise bad(f"spline arrays differ in length (knots {len(knots)}, values {len(values)}, "
                      f"slopes {len(slopes)})")
        if not np.all(np.diff(knots) > 0):
            raise bad("spline knots are not strictly increasing")
        if knots[0] < 0:
            raise bad(f"spline knots must be >= 0 (shifted velocities), first is {knots[0]!r}")
        sv = array(doc, "support_vectors")
        dc = array(doc, "dual_coef")
        if len(sv) != len(dc):
            raise bad(f"support_vectors ({len(sv)}) and dual_coef ({len(dc)}) differ in length")
        if np.any(np.abs(dc) > C * (1 + 1e-9)):
            raise bad("dual_coef outside [-C, C]")
        tr = field(doc, "training")
        if not isinstance(tr, dict):
            raise bad("field 'training' must be an object")

        model = cls(C=C, epsilon=epsilon, offset=given_offset, solver=solver, backend=backend,
                    tol=tol)
        model.offset_ = offset
        model.intercept_ = intercept
        model.linear_coef_ = linear
        model.knots_, model.knot_values_, model.knot_slopes_ = knots, values, slopes
        model.support_vectors_, model.dual_coef_ = sv, dc
        model.support_ = None        # training-set indices are not part of the file
        info = {}
        for key, kind in (("n_samples", int), ("n_knots", int), ("n_support", int),
                          ("n_on_tube", int),
                          ("n_iter", int), ("objective", float), ("dual_objective", float),
                          ("max_abs_residual", float), ("fit_time_s", float),
                          ("solver", str), ("status", str)):
            value = tr.get(key)
            ok = value is None or (isinstance(value, str) if kind is str else
                                   isinstance(value, (int, float)) and not isinstance(value, bool)
                                   and (kind is float or float(value).is_integer()))
            if not ok:
                raise bad(f"field 'training.{key}' must be {kind.__name__}, got {value!r}")
            info[key] = value
        vr = tr.get("velocity_range", [float("nan")] * 2)
        if not (isinstance(vr, list) and len(vr) == 2 and all(
                isinstance(e, (int, float)) and not isinstance(e, bool) for e in vr)):
            raise bad(f"field 'training.velocity_range' must be [min, max], got {vr!r}")
        nan = float("nan")
        model.objective_ = float(nan if info["objective"] is None else info["objective"])
        model.dual_objective_ = float(nan if info["dual_objective"] is None
                                      else info["dual_objective"])
        model.max_abs_residual_ = float(nan if info["max_abs_residual"] is None
                                        else info["max_abs_residual"])
        model.fit_time_ = float(nan if info["fit_time_s"] is None else info["fit_time_s"])
        model.n_iter_ = int(info["n_iter"] or 0)
        model.n_samples_ = int(info["n_samples"] or 0)
        model.n_on_tube_ = None if info["n_on_tube"] is None else int(info["n_on_tube"])
        model.status_ = info["status"] or ""
        model.solver_ = info["solver"] or ""
        model.velocity_range_ = (float(vr[0]), float(vr[1]))
        model._build_fast_path()
        return model
