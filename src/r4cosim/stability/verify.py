"""``--verify``: the verdict checked by the nonlinear co-simulation (the host's ``run()``).

The plate starts at rest at X* + delta (delta = 0.1 mm on each axis, smaller for an unstable
loop so that the first torques stay far below the motors' limit) with the reference at X* + delta
for the first sample and at X* after it: the controller sees the perturbation from t_1 on, as
its first-sample rule (no derivative kick on sample 0) has it. The FMU starts as a run starts it
(drive torques zero, integral zero, the quantizer as the user set it), so the linear model is
started from the same state: the plant's start state minus the rest state, the controller's
state minus the one that holds tau* (an integral of F*/Ki), the delay line empty; a law without
integral (adaptive) that cannot hold tau* gets the difference as a constant torque at the plant
input. The linear closed loop (:func:`r4cosim.stability.loop.closed_loop`) predicts the plate's
response over the same samples.

The tolerance is stated in the result. Agreement: the same verdict (a stable loop's co-simulation runs to the end and stays within the
tolerance of the prediction; an unstable one's grows at least tenfold or trips a guard), and for
a stable loop the largest difference of plate position within ``tol = 5 % of the predicted
response + 3 encoder counts at the plate (when the quantizer is on) + 1 nm``.
``growth_per_step``: the co-simulation's deviation envelope (maximum over 20-sample windows,
shorter for a short run), (last / first) ** (1 / steps), taken before the torque reaches half the
motors' 127 N.m (None when it gets there at once, as an encoder count times a large Kd / h does).
The run's emergency-stop guards are off: a diverging probe is short (until the predicted response
has grown a thousandfold) and the FMU's torque envelope bounds it.
"""

import math

import numpy as np
import control
import scipy.linalg

from r4cosim.stability.common import H_S, NONSMOOTH_SWITCH, parse_params

__all__ = ["verify", "PERTURBATION_M", "T_STABLE_S"]

PERTURBATION_M = 1e-4
T_STABLE_S = 0.2
#: largest first-sample torque (N.m) the perturbation of an unstable loop may cause
TAU_START_NM = 5.0
ENVELOPE = 20


def _controller_rest(lc, tau0):
    """Controller state that holds tau* at zero error, and the torque it cannot hold."""
    Kc = lc.Kcore
    nc = Kc.nstates
    if nc == 0:
        return np.zeros(0), -np.asarray(tau0, float)
    Ac, Cc = np.asarray(Kc.A, float).reshape(nc, nc), np.asarray(Kc.C, float).reshape(-1, nc)
    N = scipy.linalg.null_space(Ac - np.eye(nc))      # the states that stay put at zero error (integrals)
    if N.size == 0:
        return np.zeros(nc), -np.asarray(tau0, float)
    xc = N @ np.linalg.lstsq(lc.Hout @ Cc @ N, tau0, rcond=None)[0]
    return xc, lc.Hout @ Cc @ xc - tau0


def _envelope_growth(dev, stop):
    a = np.linalg.norm(dev[:stop], axis=1)
    w = max(2, min(ENVELOPE, a.size // 4))     # a short (diverging) run gets short windows
    n = a.size // w
    if n < 2:
        return None
    env = a[:n * w].reshape(n, w).max(axis=1)
    if env[0] <= 0 or env[-1] <= 0:
        return None
    return float((env[-1] / env[0]) ** (1.0 / ((n - 1) * w)))


def _prediction(T, Pd, lc, info, delta, n, delay):
    labels = list(T.state_labels)
    x0 = np.zeros(T.nstates)
    plant = [s for s in labels if s.startswith("plant_")]
    off = np.zeros(len(plant))
    so = np.asarray(info.get("start_offset", np.zeros(len(plant))), float)
    off[:so.size] = so
    for i in range(3):
        off[plant.index(f"plant_x[{i + 1}]")] += delta[i]
    x0[:len(plant)] = off
    xc_rest, d_off = _controller_rest(lc, info["tau0"])
    iq = [list(Pd.output_labels).index(f"q[{i}]") for i in range(1, 5)]
    e0 = lc.Rr @ delta - lc.Mq @ (np.asarray(Pd.C)[iq] @ off) + (0 if lc.e_rest is None else lc.e_rest)
    for k, name in enumerate(lc.Kcore.state_labels):
        host = e0[int(name.split("[")[1][:-1]) - 1] if name.startswith("e_prev") else 0.0
        x0[labels.index(f"ctrl_{name}")] = host - xc_rest[k]
    for k, name in enumerate(labels):
        if name.startswith("delay_buf"):
            x0[k] = -(info["tau0"][int(name.split("[")[1][:-1]) - 1] + d_off[int(name.split("[")[1][:-1]) - 1])
    t = np.arange(n) * H_S
    U = np.zeros((T.ninputs, n))
    U[:3, 0] = delta
    if lc.e_rest is not None:   # the law's error at the rest point, as a constant reference offset
        U[:3, :] += np.linalg.lstsq(lc.Rr, lc.e_rest, rcond=None)[0][:, None]
    U[3:7, :] = d_off[:, None]
    r = control.forced_response(T, t, U, X0=x0)
    outs = list(T.output_labels)
    y = np.asarray(r.outputs)
    return (y[[outs.index(f"x[{i}]") for i in range(1, 4)]].T,
            y[[outs.index(f"tau[{i}]") for i in range(1, 5)]].T + (info["tau0"] + d_off)[None, :])


def verify(res, P, Pd, lc, info, path, params, gains, payload_kg, delay, size_m=PERTURBATION_M):
    """Co-simulate the perturbed rest point and compare with the linear prediction (module docstring)."""
    from r4cosim.host.run import run, DEFAULT_GUARDS
    from r4cosim.host.trajectories import Trajectory
    from r4cosim.stability.loop import closed_loop
    X = np.asarray(res["at"], float)
    stable = res["stable"]
    T = closed_loop(Pd, lc, delay, disturbance=True)
    delta = np.full(3, size_m)
    n = int(round(T_STABLE_S / H_S))
    if not stable:
        # shrink the perturbation until the first torques are small, and stop once the predicted
        # response has grown a thousandfold (or after T_STABLE_S)
        _, tau = _prediction(T, Pd, lc, info, delta, 3, delay)
        first = np.max(np.abs(tau - tau[0]))
        if first > TAU_START_NM:
            delta = delta * TAU_START_NM / first
        rho = max(res["spectral_radius"], 1.0 + 1e-6)
        n = min(n, 100 + int(3 * math.log(1e3) / math.log(rho)))    # a thousandfold, thrice over
        xl, _ = _prediction(T, Pd, lc, info, delta, n, delay)
        a = np.linalg.norm(xl, axis=1)
        big = np.flatnonzero(a > 1e3 * np.linalg.norm(delta))
        n = max(100, int(big[0]) + ENVELOPE) if big.size else n
    x_lin, tau_lin = _prediction(T, Pd, lc, info, delta, n, delay)
    t = np.arange(n + 1) * H_S
    Xd = np.tile(X, (n + 1, 1))
    Xd[0] += delta
    z = np.zeros_like(Xd)
    traj = Trajectory("verify", t, Xd, z, z.copy(), (0.0, t[-1]))
    pv = parse_params(params)
    for i in range(3):
        pv[f"x_start[{i + 1}]"] = float(X[i] + delta[i])
    # guards off: a diverging probe is short (a thousandfold growth), the FMU's envelope limits the
    # torque, and the comparison stops before half the torque limit anyway
    off = {g: 0.0 for g in ("torque_limit_Nm", "workspace_radius_m", "tracking_error_m", "min_singular_value")}
    off.update(z_min_m=-math.inf, z_max_m=math.inf)
    r = run(traj, res["controller"], plant=path, params=pv, gains=gains, payload_kg=payload_kg, delay=delay,
            guards=off)
    m = min(r.steps, n)
    dev = r.X[:m] - X[None, :]
    lim = DEFAULT_GUARDS["torque_limit_Nm"]
    sat = np.flatnonzero(np.max(np.abs(r.tau_cmd[:m]), axis=1) > 0.5 * lim)
    stop = int(sat[0]) if sat.size else m
    growth = _envelope_growth(dev, stop)
    growth_lin = _envelope_growth(x_lin, min(stop, n))
    diff = float(np.max(np.abs(dev[:stop] - x_lin[:stop]))) if stop else None
    quant = 3 * _count_m(path, pv, lc) if _has_quantizer(path, pv) else 0.0
    tol = 0.05 * float(np.max(np.abs(x_lin[:stop]))) + quant + 1e-9 if stop else None
    a = np.linalg.norm(dev, axis=1)
    grew = bool(a.size and (not r.completed or a.max() >= 10 * a[0]))
    if stable:
        agrees = bool(r.completed and diff is not None and diff <= tol)
    else:   # growth is not measurable when the torque saturates at once (a quantizer's counts do that)
        agrees = bool(grew and (growth is None or growth > 1.0))
    why = None
    if stable and not agrees and r.completed:
        why = (f"the responses differ by {diff:.3g} m, more than the tolerance: the co-simulation leaves the linear "
               f"range of the plant (peak arm speed {float(np.max(np.abs(r.w[:m]))):.3g} rad/s); the usual cause is a "
               "smoothed Coulomb friction, linearized at w = 0 and linear only far below its w_eps: try "
               "--param friction_on=0")
    elif not agrees:
        why = "the co-simulation's verdict is not the linear model's"
    return {"method": "co-simulation", "agrees": agrees, "why": why,
            "max_deviation_m": diff, "tolerance_m": tol if stable else None,
            "growth_per_step": growth, "growth_per_step_linear": growth_lin,
            "perturbation_m": delta.tolist(), "steps": int(m), "compared_steps": int(stop),
            "co_simulation_completed": bool(r.completed), "co_simulation_status": r.status,
            "peak_deviation_m": float(np.max(np.abs(dev))) if m else None,
            "route": "host run() of the plant FMU (nonlinear, quantizer as set) against the linear closed loop"}


def _has_quantizer(path, pv):
    from r4cosim.stability.common import read_description
    names = {v.name: v for v in read_description(path).modelVariables}
    if NONSMOOTH_SWITCH not in names:
        return False
    v = pv.get(NONSMOOTH_SWITCH, names[NONSMOOTH_SWITCH].start)
    return str(v).strip() not in ("0", "0.0", "false", "False")


def _count_m(path, pv, lc):
    from r4cosim.stability.common import read_description
    names = {v.name: v for v in read_description(path).modelVariables}
    counts = float(pv.get("counts_per_rev", names["counts_per_rev"].start)) if "counts_per_rev" in names else None
    if not counts:
        return 0.0
    dx_dq = lc.Mq if lc.Mq.shape[0] == 3 else np.linalg.pinv(lc.Rr)     # m per rad of one encoder
    return 2 * math.pi / counts * float(np.max(np.abs(dx_dq)))
