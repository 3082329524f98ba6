"""The linear controller model against the host's own controller step.

Both linearization routes share the controller model of :mod:`r4cosim.stability.loop` (and for
the paper's PID its integral pole decides the verdict), so it is checked on its own: the host's
step (``Controller.step``, the compiled law the loop calls) at rest, an impulse of +-eps on one
measured angle or one reference axis at sample K0 (past the first-sample rule), central
differences of the commanded torques over N samples; against the impulse response of the linear
model, tau = Hout F + Kg dq, F = Kcore(e), e = e_rest + Rr r - Mq dq, whose Markov parameters
are D at lag 0 and C A^(k-1) B after it. Each lag is compared on its own scale (the derivative
kick Kd / h at lag 0 is 1e7 times the integral's Ki h at the later lags, which decide the slow
pole).
"""

import numpy as np

from r4cosim.stability.verify import host_torques, rest_setup

__all__ = ["check_controller", "EPS_RAD", "EPS_M", "N_LAGS", "TOL"]

#: impulse sizes: rad on an angle, m on a reference axis (central differences: error O(eps^2))
EPS_RAD = 1e-4
EPS_M = 1e-5
#: samples compared, and where the impulse comes
N_LAGS = 40
K0 = 3
#: largest relative difference per lag for agreement
TOL = 1e-4


def _markov_linear(lc, n):
    """(q channels, r channels) impulse responses of the linear controller: arrays (n, 4, m)."""
    A, B, C, D = lc.core()
    out = []
    for E, extra in ((-lc.Mq, lc.Kg), (lc.Rr, 0.0)):
        h = [lc.Hout @ D @ E + extra]
        AkB = B
        for _ in range(1, n):
            h.append(lc.Hout @ C @ AkB @ E)
            AkB = A @ AkB
        out.append(np.array(h))
    return out


def _host_torques(ctrl, geo, X, q0, Xd, dq=None, k_dq=K0):
    out, st = host_torques(ctrl, geo, X, q0, Xd, dq, k_dq)
    if st:
        raise RuntimeError(f"the host's controller returned status {st} at rest")
    return out


def check_controller(controller, gains, X, lc, info, n=N_LAGS):
    """Impulse responses of the host's controller step against the linear controller model
    (module docstring), the host's law placed at the rest the linear model describes (the static
    torque held: :func:`r4cosim.stability.verify.rest_setup`). ``info``: the plant's operating
    point (``q0``, ``tau0``). Returns a dict (``agrees``, ``max_rel_difference``, ``worst``...)."""
    from r4cosim.controllers import make_controller
    from r4cosim.controllers.kinematics import jacobian
    X = np.asarray(X, float)
    geo = make_controller(controller, **(gains or {})).geometry
    X_ref, _, law, rest, _ = rest_setup(lc, info, X, geo, controller, gains)
    ctrl = law()
    q0 = info["q0"]
    Xd = np.tile(X_ref, (n + K0, 1))
    hq, hr = _markov_linear(lc, n)
    if lc.kind == "joint-pid":
        # the model keeps the integral on range(Jm) only (a rigid plate moves q there): impulses
        # along Jm's columns
        Jm = jacobian(X, geo)
        dirs_q = [Jm[:, i] / np.linalg.norm(Jm[:, i]) for i in range(3)]
    else:
        dirs_q = list(np.eye(4))
    worst = (0.0, None, None)
    per_lag = np.zeros(n)
    for kind, dirs, H, eps in (("q", dirs_q, hq, EPS_RAD), ("r", list(np.eye(3)), hr, EPS_M)):
        for j, d in enumerate(dirs):
            if kind == "q":
                tp = _host_torques(ctrl, geo, X, q0, Xd, eps * d)
                tm = _host_torques(ctrl, geo, X, q0, Xd, -eps * d)
            else:
                Xp, Xm = Xd.copy(), Xd.copy()
                Xp[K0] += eps * d
                Xm[K0] -= eps * d
                tp = _host_torques(ctrl, geo, X, q0, Xp)
                tm = _host_torques(ctrl, geo, X, q0, Xm)
            host = (tp - tm)[K0:] / (2 * eps)
            lin = H @ d if kind == "q" else H[:, :, j]
            scale = np.maximum(np.max(np.abs(lin), axis=1), 1e-6 * np.max(np.abs(lin)))
            rel = np.max(np.abs(host - lin), axis=1) / scale
            per_lag = np.maximum(per_lag, rel)
            k = int(np.argmax(rel))
            if rel[k] > worst[0]:
                worst = (float(rel[k]), f"{'angle' if kind == 'q' else 'reference'} {j + 1}", k)
    return {"method": "finite differences of the host's controller step (Controller.step) at rest (holding the "
                      "static torque): an impulse of "
                      f"+-{EPS_RAD:g} rad on each measured angle and +-{EPS_M:g} m on each reference axis, "
                      f"{n} samples of commanded torque, each lag on its own scale, against the linear controller's "
                      "impulse response",
            "max_rel_difference": worst[0], "worst": {"input": worst[1], "lag": worst[2]},
            "max_rel_difference_after_lag_1": float(np.max(per_lag[2:])) if n > 2 else None,
            "agrees": bool(worst[0] <= TOL), "tolerance": TOL, "host_holds_the_rest": rest["host_holds_the_rest"]}
