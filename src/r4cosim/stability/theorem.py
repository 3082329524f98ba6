"""Theorem 1 of the paper (the dual-space adaptive law, eqs. 12-14): its two sufficient
conditions and its conclusion, evaluated on runs.

Conditions
    (a) Q = [[lambda_min(Kpc), c], [c, lambda_min(Kdc) / (2 lambda0)]], c = (|Kdc| + 1.5 rho1 |M|) / 2
        (eq. 16), positive definite; rho1 = max |Xd_dot| (m/s) of the trajectory, |M| (kg/m)
        maximized over the trajectory's region (Ceq's part neglected).
    (b) V of eqs. 30-31 positive definite, which needs Kpc > lambda0^2 lambda_max(Meq) (N/m),
        Meq = Mtot I + Itot Jm^T Jm, at the rest point and over each trajectory's region.

Conclusion (eqs. 15, 39)
    The Cartesian error e_ss = [ec; ec_dot] converges to a residual set. With the disturbance of
    eq. 25, d(t) = Jm^T Itot_hat (J~ Xdd_d + J~_dot Xd_dot), J~ = Jm(Xd) - Jm(X) and
    J~_dot = Jm_dot(Xd, Xd_dot) - Jm_dot(X, X_dot), bounded by d_max, eq. 39 reads
    dV/dt <= -lambda lambda_min(Q) |e_ss|^2 + |ec_dot + lambda ec| d_max, and since
    |ec_dot + lambda ec| <= sqrt(1 + lambda^2) |e_ss|, V decreases outside the ball
    |e_ss| <= r = sqrt(1 + lambda^2) d_max / (lambda lambda_min(Q)). We report r as
    ``residual_bound`` (m, an upper bound on |ec| there; SI numbers, the O() constants of eq. 15
    taken as 1 and its O(1/gamma_s) projection term left out, as the paper's own example does),
    with lambda = lambda0 / (1 + max |ec|), its smallest value on the run. d(t) comes from runs of
    the paper's trajectories with the adaptive law on the chosen plant (X from the plant's x
    output, X_dot = H w, Itot_hat the law's estimate, every 1 ms of the metric window); the
    measured error is max |Xd - X| over the same window. The bound "holds" when the measured
    error is below it; ``factor`` is bound / measured. Without (a) and (b) the theorem gives no
    bound (the ball needs Q and V positive definite): the numbers are then reported as what the
    formula would give, not as a guarantee.
"""

import math

import numpy as np
import scipy.optimize
from numba import njit

from r4cosim.controllers.kinematics import (cartesian_mass_matrix, check_pose, ik_into, jacobian_into,
                                            jdot_xdot_into)
from r4cosim.stability.common import HOME

__all__ = ["theorem1", "meq_derivative_norm", "disturbance_eq25", "conclusion", "not_applicable",
           "MTOT_DEFAULT", "ITOT_DEFAULT", "DECIMATE"]

#: identified parameter set, used when the plant FMU does not report its masses
MTOT_DEFAULT, ITOT_DEFAULT = 0.625, 0.012
#: samples of a run between two evaluations of d(t) (10 = every 1 ms)
DECIMATE = 10


def paper_trajectories():
    """The paper's three trajectories: name -> Trajectory."""
    from r4cosim.host import trajectories as trj
    return {"spiral": trj.spiral(), "pick_and_place_0.08s": trj.pick_and_place(t_move=0.08),
            "vertical": trj.vertical()}


def not_applicable(controller):
    return {"applies": False,
            "why": f"Theorem 1 is about the dual-space adaptive law (eqs. 12-14, its lambda0 and adaptation); "
                   f"'{controller}' is not that law, so neither its conditions nor its residual bound say "
                   "anything about it"}


def meq_derivative_norm(X, Mtot, Itot, geo=None, eps=1e-6):
    """|M| = max over unit v of || sum_k v_k dMeq/dX_k ||_2 (kg/m) at X; dMeq/dX by central differences.

    The maximum over the sphere: a 256-point Fibonacci half-sphere (the norm is even in v), then
    Nelder-Mead on the two angles from the best point.
    """
    X = np.asarray(X, float)
    D = []
    for k in range(3):
        dx = np.zeros(3); dx[k] = eps
        D.append((cartesian_mass_matrix(X + dx, Mtot, Itot, geo) - cartesian_mass_matrix(X - dx, Mtot, Itot, geo)) / (2 * eps))
    D = np.array(D)
    D = 0.5 * (D + D.transpose(0, 2, 1))          # Meq is symmetric: so is each dMeq/dX_k
    n = 256
    i = np.arange(n) + 0.5
    th = np.arccos(1 - i / n)
    ph = math.pi * (1 + 5 ** 0.5) * i

    def unit(t, p):
        return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1)

    def norms(V):                                  # spectral norm of symmetric 3x3 = max |eig|
        return np.abs(np.linalg.eigvalsh(np.einsum("...k,kij->...ij", V, D))).max(-1)
    vals = norms(unit(th, ph))
    b = int(np.argmax(vals))
    r = scipy.optimize.minimize(lambda a: -norms(unit(a[0], a[1])), [th[b], ph[b]], method="Nelder-Mead",
                                options={"xatol": 1e-6, "fatol": 1e-10})
    return float(max(-r.fun, vals[b]))


def _region_points(traj, geo=None, n=(7, 7, 3)):
    """Grid of the region a trajectory visits: its bounding box, limited to the largest x-y radius
    it reaches (the pick-and-place box whole, the spiral's disk, the vertical's line), reachable."""
    lo, hi = traj.Xd.min(0), traj.Xd.max(0)
    rmax = float(np.max(np.hypot(traj.Xd[:, 0], traj.Xd[:, 1])))
    if hi[0] - lo[0] < 1e-9 and hi[1] - lo[1] < 1e-9:
        n = (1, 1, 11)                  # a vertical line: sample it finely
    axes = [np.linspace(lo[i], hi[i], n[i]) if hi[i] - lo[i] > 1e-9 else np.array([lo[i]]) for i in range(3)]
    pts = np.array(np.meshgrid(*axes, indexing="ij")).reshape(3, -1).T
    pts = [p for p in pts if math.hypot(p[0], p[1]) <= rmax * (1 + 1e-9) + 1e-12 and check_pose(p, geo) is None]
    return pts, (lo, hi, rmax)


def theorem1(Kp=8000.0, Kd=40.0, lambda0=100.0, Mtot=MTOT_DEFAULT, Itot=ITOT_DEFAULT, geo=None,
             at=HOME, trajectories=None):
    """Both sufficient conditions of Theorem 1 (module docstring); the defaults are Table V's gains.

    (a) Q = [[lambda_min(Kpc), c], [c, lambda_min(Kdc) / (2 lambda0)]], c = (|Kdc| + 1.5 rho1 |M|) / 2,
        positive definite; rho1 = max |Xd_dot| (m/s) of the trajectory, |M| (kg/m) maximized
        over the trajectory's bounding box (reachable grid points; Ceq's part neglected).
    (b) Kpc > lambda0^2 lambda_max(Meq) (N/m), Meq = Mtot I + Itot Jm^T Jm, at the rest point and
        over each trajectory's region.

    Kpc = Kp I, Kdc = Kd I (scalar gains). ``trajectories``: name -> Trajectory (default
    :func:`paper_trajectories`).
    """
    if trajectories is None:
        trajectories = paper_trajectories()
    lam_at = float(np.max(np.linalg.eigvalsh(cartesian_mass_matrix(at, Mtot, Itot, geo))))
    M_at = meq_derivative_norm(at, Mtot, Itot, geo)
    d_half = Kd / (2 * lambda0)
    M_pd = (2 * math.sqrt(Kp * d_half) - Kd) / 1.5     # Q PD iff 1.5 rho1 |M| < 2 sqrt(Kp Kd / (2 lambda0)) - Kd
    out = {"applies": True, "Kpc": Kp, "Kdc": Kd, "lambda0": lambda0, "Mtot_kg": Mtot, "Itot_kg_m2": Itot,
           "at": list(map(float, at)), "M_norm_at": M_at, "lambda_max_Meq_at_kg": lam_at,
           "condition_b_at": {"holds": bool(Kp > lambda0 ** 2 * lam_at), "needs_Kpc_above": lambda0 ** 2 * lam_at,
                              "margin_N_per_m": Kp - lambda0 ** 2 * lam_at},
           "M_norm_definition": "max over unit v of ||sum_k v_k dMeq/dX_k||_2, Meq = Mtot I + Itot Jm^T Jm, "
                                "central differences; Ceq's part neglected",
           "trajectories": {}}
    for name, tr in trajectories.items():
        rho1 = float(np.max(np.linalg.norm(tr.Xd_dot, axis=1)))
        pts, (lo, hi, rmax) = _region_points(tr, geo)
        Ms = [meq_derivative_norm(p, Mtot, Itot, geo) for p in pts]
        lams = [float(np.max(np.linalg.eigvalsh(cartesian_mass_matrix(p, Mtot, Itot, geo)))) for p in pts]
        Mn = max(Ms)
        c = (Kd + 1.5 * rho1 * Mn) / 2
        Q = np.array([[Kp, c], [c, d_half]])
        lmin = float(np.min(np.linalg.eigvalsh(Q)))
        lam = max(lams)
        out["trajectories"][name] = {
            "rho1_m_s": rho1, "region": {"box_min": lo.tolist(), "box_max": hi.tolist(), "max_xy_radius": rmax,
                                          "points": len(pts)},
            "M_norm": Mn, "Q": Q.tolist(),
            "condition_a": {"holds": bool(lmin > 0), "lambda_min_Q": lmin,
                            "M_norm_limit": M_pd / rho1 if rho1 > 0 else float("inf"),
                            "margin_M_norm": (M_pd / rho1 - Mn) if rho1 > 0 else float("inf")},
            "lambda_max_Meq_kg": lam,
            "condition_b": {"holds": bool(Kp > lambda0 ** 2 * lam), "needs_Kpc_above": lambda0 ** 2 * lam,
                            "margin_N_per_m": Kp - lambda0 ** 2 * lam},
        }
    out["note"] = ("Theorem 1 is sufficient, not necessary: a failed condition beside a stable linearized "
                   "loop (and a stable co-simulation) is a finding about the theorem's conservatism")
    return out


# ------------------------------------------------------------------ the conclusion, on runs

@njit(cache=True)
def _d_norms(X, W, Xd, Vd, Ad, Itot_hat, geo):
    """|d| of eq. 25 per sample (see :func:`disturbance_eq25`)."""
    n = X.shape[0]
    out = np.empty(n)
    q = np.empty(4); qd = np.empty(4); qp = np.empty(4); qm = np.empty(4)
    Jx = np.empty((4, 3)); Jd = np.empty((4, 3)); Jp = np.empty((4, 3)); Jn = np.empty((4, 3))
    jdv = np.empty(4)
    eps = 1e-7
    for k in range(n):
        ik_into(X[k], geo, q)
        jacobian_into(X[k], q, geo, Jx)
        V = np.linalg.pinv(Jx) @ W[k]                  # X_dot = H w
        Xp = X[k] + eps * V
        Xm = X[k] - eps * V
        ik_into(Xp, geo, qp); jacobian_into(Xp, qp, geo, Jp)
        ik_into(Xm, geo, qm); jacobian_into(Xm, qm, geo, Jn)
        ik_into(Xd[k], geo, qd); jacobian_into(Xd[k], qd, geo, Jd)
        jdot_xdot_into(Xd[k], qd, Vd[k], geo, jdv)
        # J~ Xdd_d + J~_dot Xd_dot = qdd_d - Jm(X) Xdd_d - Jm_dot(X, X_dot) Xd_dot
        u = Jd @ Ad[k] + jdv - Jx @ Ad[k] - (Jp - Jn) @ Vd[k] / (2 * eps)
        d = Jx.T @ (Itot_hat[k] * u)
        out[k] = np.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
    return out


def disturbance_eq25(result, traj, geo=None, every=DECIMATE):
    """|d(t)| (N) of eq. 25 along a run of the adaptive law, every ``every`` samples of its
    metric window: d = Jm(X)^T Itot_hat (J~ Xdd_d + J~_dot Xd_dot).

    J~ Xdd_d + J~_dot Xd_dot = qdd_d - (Jm(X) Xdd_d + Jm_dot(X, X_dot) Xd_dot), qdd_d = Jm(Xd) Xdd_d
    + Jm_dot(Xd, Xd_dot) Xd_dot; Jm_dot(X, X_dot) u by a central difference of Jm along X_dot.
    Returns (t, |d|, |ec|) at those samples."""
    from r4cosim.controllers.kinematics import GEOMETRY_NOMINAL
    geo = GEOMETRY_NOMINAL if geo is None else np.asarray(geo, float)
    t0, t1 = traj.window
    idx = np.flatnonzero((result.t >= t0 - 1e-12) & (result.t <= t1 + 1e-12))[::every]
    j = np.clip(np.rint((result.t[idx] - traj.t[0]) / (traj.t[1] - traj.t[0])).astype(int), 0, traj.t.size - 1)
    c = np.ascontiguousarray
    d = _d_norms(c(result.X[idx]), c(result.w[idx]), c(traj.Xd[j]), c(traj.Xd_dot[j]), c(traj.Xd_ddot[j]),
                 c(result.signals["Itot_hat"][idx]), geo)
    e = np.linalg.norm(result.Xd[idx] - result.X[idx], axis=1)
    return result.t[idx], d, e


def conclusion(conditions, runs, trajectories, lambda0, geo=None):
    """The residual bound of eq. 39 beside the measured error, per trajectory (module docstring).

    ``conditions``: the dict of :func:`theorem1`; ``runs``: name -> RunResult of the adaptive law
    on ``trajectories[name]``. Returns name -> dict."""
    out = {}
    for name, res in runs.items():
        tr = conditions["trajectories"].get(name)
        if not res.completed:
            out[name] = {"evaluated": False, "why": f"the run did not complete: {res.status}"}
            continue
        t, d, e = disturbance_eq25(res, trajectories[name], geo)
        e_max = float(np.max(e))
        lam = lambda0 / (1.0 + e_max)
        lmin = tr["condition_a"]["lambda_min_Q"]
        bound = math.sqrt(1 + lam ** 2) * float(np.max(d)) / (lam * lmin) if lmin > 0 else None
        guaranteed = bool(tr["condition_a"]["holds"] and tr["condition_b"]["holds"])
        out[name] = {
            "evaluated": True, "samples": int(t.size), "window_s": [float(t[0]), float(t[-1])],
            "d_peak_N": float(np.max(d)), "d_rms_N": float(np.sqrt(np.mean(d ** 2))),
            "lambda_1_per_s": lam, "lambda_min_Q": lmin,
            "residual_bound_m": bound,
            "tracking_error_peak_m": e_max, "tracking_error_rms_m": float(np.sqrt(np.mean(e ** 2))),
            "holds": None if bound is None else bool(e_max <= bound),
            "factor": None if bound is None or e_max == 0 else bound / e_max,
            "guaranteed": guaranteed,
        }
    return out
