"""One verdict: a controller on a plant at a rest point (:func:`analyze`), and the checks that
back it: the other linearization route, Theorem 1 for the adaptive law, and the co-simulation
of :mod:`r4cosim.stability.verify`."""

import math

import numpy as np
import scipy.optimize

from r4cosim.controllers.kinematics import jacobian
from r4cosim.host.errors import ConfigError
from r4cosim.stability.common import (H_S, HOME, auto_method, check_rest_point, controller_of, param_value,
                                      parse_params, read_description, resolve)
from r4cosim.stability.hidden import TOL as PBH_TOL, hidden_modes
from r4cosim.stability.linearize import discretize, linearize_plant
from r4cosim.stability.loop import closed_loop, controller_model, delay_margin_samples, loop_transfers
from r4cosim.stability.margins import axis_margins, disk_margin
from r4cosim.stability import theorem as thm

__all__ = ["analyze", "analyze_linear", "route_check", "POLE_TOL"]

#: poles of the two routes agree when within this (the issue's and the tests' tolerance)
POLE_TOL = 1e-6
NOT_DEFINED = "not defined: the loop is unstable"
#: what the route cross-check does and does not check
COVERS = ("the plant's linearization only: the FMU differentiated again by the other route (its own rest-point "
          "solve and, for cs, its own identification from torque impulses). Both routes share the controller model "
          "(checked against the host's controller step in controller_check), the static torque tau* = H^T F*, the "
          "closed-loop assembly and the verdict code (checked by the co-simulation of --verify)")


def _plant_mass(path, params):
    """(Mtot, Itot) of the plant for Theorem 1: the FMU's parameters if it has them."""
    vals = [param_value(path, params, n) for n in ("M_plate", "M_forearm", "I_act", "I_arm")]
    if all(v is not None for v in vals):
        return vals[0] + 2 * vals[1], vals[2] + vals[3]
    return thm.MTOT_DEFAULT, thm.ITOT_DEFAULT


def min_damping(poles, h=H_S):
    """Smallest damping ratio of discrete poles (z = exp(s h)), poles at the origin left out."""
    p = np.asarray(poles, complex)
    p = p[np.abs(p) > 1e-9]
    if not p.size:
        return None
    s = np.log(p) / h
    with np.errstate(all="ignore"):
        zeta = -s.real / np.abs(s)
    zeta = zeta[np.isfinite(zeta)]
    return float(np.min(zeta)) if zeta.size else None


def _pole_list(p):
    return [[float(z.real), float(z.imag)] for z in sorted(p, key=lambda z: (-abs(z), z.imag))]


def analyze_linear(Pd, lc, delay=0, margins=True, pbh_tol=None):
    """Verdict and margins of the discrete plant ``Pd`` in the loop of ``lc``.

    The verdict comes from the poles a minimal realization keeps (:mod:`~r4cosim.stability.hidden`)
    and from every set-aside pole on or outside the unit circle (internal stability: a mode no
    output sees still diverges); margins only for a stable loop (None otherwise). ``pbh_tol``:
    the PBH tolerance of the plant model's route (``info["pbh_tol"]``; default: exact model)."""
    T = closed_loop(Pd, lc, delay, disturbance=True)
    kept_margins = []
    kept, aside = hidden_modes(T.A, T.B, T.C, T.state_labels, tol=pbh_tol or PBH_TOL, margins=kept_margins)
    deciding = np.concatenate([kept, [a["pole"] for a in aside if a["counts"]]])
    rho = float(np.max(np.abs(deciding))) if deciding.size else 0.0
    stable = bool(rho < 1.0)
    weakest = min(kept_margins, key=lambda m: min(m[1], m[2])) if kept_margins else None
    res = {"stable": stable, "spectral_radius": rho, "poles": _pole_list(kept),
           "poles_set_aside": [{"pole": [a["pole"].real, a["pole"].imag], "no_input_reaches_it": a["unreached"],
                                "no_output_sees_it": a["unseen"], "states": a["states"],
                                "pbh_margin": {"reach": a["pbh_reach"], "see": a["pbh_see"]},
                                "decides_verdict": a["counts"],
                                "why": (("on or outside the unit circle: a hidden mode still diverges (internal "
                                         "stability), so it decides the verdict") if a["counts"] else
                                        ("inside the unit circle: it decays whatever the loop does" if abs(a["pole"]) < 1
                                         else "exactly 1, of states no input reaches and no output sees: a constant "
                                              "nothing moves"))}
                               for a in aside],
           "hidden_modes_deciding": [[a["pole"].real, a["pole"].imag] for a in aside if a["counts"]],
           "pbh_tolerance": pbh_tol or PBH_TOL,
           "pbh_margin_smallest_kept": (None if weakest is None else
                                        {"pole": [weakest[0].real, weakest[0].imag], "reach": weakest[1],
                                         "see": weakest[2]}),
           "n_states": int(T.nstates), "min_damping": min_damping(deciding)}
    none = {"disk_margin": None, "disk_gain_margin_db": None, "disk_phase_margin_deg": None,
            "disk_margin_omega_rad_s": None, "gain_margin_db": None, "phase_margin_deg": None,
            "delay_margin_samples": None, "delay_margin_from_pm_samples": None, "axes": None}
    if not margins:
        return res
    if not stable or lc.kind == "zero":
        res.update(none)
        res["margins"] = NOT_DEFINED if not stable else "not defined: no feedback"
        return res
    LF, Lu = loop_transfers(Pd, lc, delay)
    dm = disk_margin(Lu)
    labels = ["x", "y", "z"] if LF.ninputs == 3 else [f"motor{i}" for i in range(1, LF.ninputs + 1)]
    axes = axis_margins(LF, labels=labels)
    gms = [abs(a["gain_margin_upper_db"]) for a in axes.values() if a["gain_margin_upper_db"] is not None]
    gms += [abs(a["gain_margin_lower_db"]) for a in axes.values() if a["gain_margin_lower_db"] is not None]
    pms = [a["phase_margin_deg"] for a in axes.values()]
    nq = sum(1 for o in Pd.output_labels if o.startswith("q["))
    iq = [list(Pd.output_labels).index(f"q[{i}]") for i in range(1, nq + 1)]
    dms = delay_margin_samples(Pd.A, Pd.B, Pd.C[iq], lc, delay,
                               set_aside=[a["pole"] for a in aside if not a["counts"]])
    dpm = [a["delay_margin_from_pm_samples"] for a in axes.values() if a["delay_margin_from_pm_samples"] is not None]
    res.update({
        "margins": "defined (stable loop)",
        "disk_margin": dm["alpha"], "disk_gain_margin_db": dm["gain_margin_db"],
        "disk_phase_margin_deg": dm["phase_margin_deg"], "disk_margin_omega_rad_s": dm["omega_rad_s"],
        "disk_method": dm["method"], "disk_margin_at": "plant input (4 torques), loop-at-a-time, skew 0",
        "gain_margin_db": min(gms) if gms else float("inf"),
        "phase_margin_deg": min(pms) if pms else float("inf"),
        "margins_broken_at": ("Cartesian force F (before tau = H^T F), one axis at a time, the others closed"
                              if LF.ninputs == 3 else "one motor torque at a time, the others closed"),
        "axes": axes,
        "delay_margin_samples": dms,
        "delay_margin_from_pm_samples": min(dpm) if dpm else None,
    })
    return res


def _has_both_routes(path):
    from r4cosim.stability.common import provides_directional_derivatives
    md = read_description(path)
    return (md.coSimulation is not None and md.coSimulation.canGetAndSetFMUstate
            and provides_directional_derivatives(md, path))


def _match(a, b):
    """Max |difference| of two pole sets paired one to one (scipy's assignment), or None."""
    a, b = np.asarray(a, complex), np.asarray(b, complex)
    if a.size != b.size:
        return None, []
    if not a.size:
        return 0.0, []
    cost = np.abs(a[:, None] - b[None, :])
    i, j = scipy.optimize.linear_sum_assignment(cost)
    d = cost[i, j]
    far = [{"first": [a[k].real, a[k].imag], "second": [b[m].real, b[m].imag], "difference": float(x)}
           for k, m, x in zip(i, j, d) if x > POLE_TOL]
    return float(d.max()), far


def route_check(path, X, params, method, payload_kg, controller, gains, delay, geo, first, tau0):
    """The verdict by the other linearization route, beside the first one's (``first``: its result)."""
    other = "cs" if method == "me" else "me"
    P, info = linearize_plant(path, X, params, other, payload_kg, return_info=True, geo=geo)
    lc = controller_model(controller, gains, X, q0=info["q0"], tau0=info["tau0"], geo=geo)
    r = analyze_linear(discretize(P), lc, delay, margins=False, pbh_tol=info.get("pbh_tol"))
    a = [complex(*p) for p in first["poles"]]
    b = [complex(*p) for p in r["poles"]]
    dmax, far = _match(a, b)
    agrees = bool(r["stable"] == first["stable"] and abs(r["spectral_radius"] - first["spectral_radius"]) < POLE_TOL)
    out = {"method": other, "covers": COVERS, "stable": r["stable"], "spectral_radius": r["spectral_radius"],
           "spectral_radius_difference": abs(r["spectral_radius"] - first["spectral_radius"]),
           "static_torque_difference_Nm": float(np.max(np.abs(info["tau0"] - tau0))),
           "n_poles": len(b), "max_pole_difference": dmax, "poles_apart": far, "agrees": agrees}
    if far:
        out["why_poles_apart"] = (
            "the co-simulation step is the FMU's own integrator (fixed-step RK4 at its internal step in the "
            "built-in plants), the Model Exchange model a zero-order hold of the exact flow: a state whose "
            "time constant is near the step moves by that integration error" + _drive_note(path, params)
            + "; run with --param h_internal=1e-6 to see both routes meet")
    return out


def _drive_note(path, params):
    """The drive lag's pole both ways, from the FMU's own tau_drive and h_internal ('' without them)."""
    tau, hi = param_value(path, params, "tau_drive"), param_value(path, params, "h_internal", H_S)
    if not tau or not hi or tau <= 0 or hi <= 0:
        return ""
    x = -hi / tau
    rk4 = (1 + x + x ** 2 / 2 + x ** 3 / 6 + x ** 4 / 24) ** (H_S / hi)
    return (f" (the drives' current loop: tau_drive = {tau * 1e6:.3g} us, h / tau_drive = {H_S / tau:.3g}; "
            f"exact exp(-h / tau_drive) = {math.exp(-H_S / tau):.4f}, RK4 at h_internal = {hi:g} s gives {rk4:.4f})")


def _quantizer_note(path, params, lc):
    counts = param_value(path, params, "counts_per_rev")
    if counts is None or counts <= 0:
        return ("encoder quantization bypassed for the linearization (quantization_on = 0): a quantized q has no "
                "derivative; in the loop it acts as measurement noise of one count")
    c = 2 * math.pi / counts
    D = lc.core()[3]
    tau = max(float(np.max(np.abs(lc.Hout @ (D @ lc.Mq[:, j])))) for j in range(lc.Mq.shape[1])) * c
    x = float(np.max(np.abs(lc.Mq))) * c if lc.Mq.shape[0] == 3 else None
    return (f"encoder quantization bypassed for the linearization (quantization_on = 0): a quantized q has no "
            f"derivative. Its effect is noise, not a pole shift: one count is {c:.3g} rad"
            + (f" (about {x:.2g} m at the plate)" if x else "")
            + f", and one count on one encoder moves the commanded torque by up to {tau:.3g} N.m in that sample "
            "(mostly through the derivative term); --verify runs the co-simulation with the quantizer as set (bypassed "
            "only to measure an unstable loop's growth, which one count times Kd / h would saturate at once)")


def analyze(controller="pid", plant="simplified", at=HOME, params=None, gains=None, delay=0,
            method="auto", payload_kg=0.0, theorem=True, margins=True, cross_check=True, verify=False):
    """Linearized stability of one controller on one plant at one rest point.

    Parameters
    ----------
    controller : str
        Controller name; ``gains`` overrides the paper's gains (by the paper's names).
    plant : str
        ``simplified``, ``highfidelity``, their ``-fmi3`` twins, or an FMU path.
    at : sequence of 3 float
        Rest point X*, m.
    params : dict or list of 'NAME=VALUE'
        Plant parameters.
    delay : int
        Host delay option, samples.
    method : {"auto", "me", "cs"}
        Linearization route (auto: ME when the FMU provides directional derivatives).
    payload_kg : float
        Constant payload, kg.
    theorem : bool
        Evaluate Theorem 1 (the adaptive law only; its conclusion runs the paper's trajectories).
    cross_check : bool
        Also linearize by the other route when the FMU has both, and compare.
    verify : bool
        Run the co-simulation check of :func:`r4cosim.stability.verify.verify`.

    Returns
    -------
    dict
        ``stable``, ``spectral_radius``, ``poles`` ([re, im]), ``poles_set_aside``, ``min_damping``,
        ``disk_margin`` (plant input, MIMO), ``gain_margin_db`` / ``phase_margin_deg`` (worst axis),
        ``axes``, ``delay_margin_samples`` (all None for an unstable loop), ``theorem1``,
        ``cross_check``, ``verification``, ``notes``...
    """
    if not isinstance(delay, int) or delay < 0 or delay > 100:
        raise ConfigError(f"--delay must be a whole number of samples from 0 to 100, got {delay}")
    ctrl = controller_of(controller, gains)
    geo = ctrl.geometry
    X = check_rest_point(at, geo)
    path = resolve(plant)
    if method == "auto":
        method = auto_method(path)
    elif method not in ("me", "cs"):
        raise ConfigError(f"--method must be auto, me or cs, got '{method}'")
    P, info = linearize_plant(path, X, params, method, payload_kg, return_info=True, geo=geo)
    Pd = discretize(P)
    lc = controller_model(controller, gains, X, q0=info["q0"], tau0=info["tau0"], geo=geo)
    res = analyze_linear(Pd, lc, delay, margins, pbh_tol=info.get("pbh_tol"))
    notes = list(lc.notes) + list(info.get("notes", []))
    if info.get("quantizer_bypassed"):
        notes.append(_quantizer_note(path, params, lc))
    Jm_model = jacobian(X, geo)
    iq = [list(Pd.output_labels).index(f"q[{i}]") for i in range(1, 5)]
    iX = [k for k, n in enumerate(P.state_labels) if n in ("x[1]", "x[2]", "x[3]")]
    dev = None
    if len(iX) == 3 and method == "me":
        dev = float(np.max(np.abs(P.C[np.ix_(iq, iX)] - Jm_model)) / np.max(np.abs(Jm_model)))
        if dev > 0.05:
            notes.append(f"the plant's dq/dx differs from the controller model's Jm by {100 * dev:.1f} %: a geometry "
                         "mismatch, or an output that is not differentiable")
    if np.any(np.abs(info["tau0"]) > 1e-9):
        if lc.kind == "zero":
            res["stable"] = False
            notes.append("the rest point needs a static torque (gravity) that the zero controller does not "
                         "apply: it is no equilibrium, whatever the poles say")
        elif lc.kind.startswith("adaptive"):
            Fs = np.linalg.lstsq(lc.Hout, info["tau0"], rcond=None)[0]
            notes.append(f"adaptive (no integral) holds the static force with an error F*/Kp = "
                         f"{np.round(1e3 * Fs / lc.gains['Kp'], 3).tolist()} mm: its equilibrium is that far "
                         "from X*; the loop is linearized at X*")
    iv = [k for k, n in enumerate(P.state_labels) if n in ("v[1]", "v[2]", "v[3]")]
    if len(iv) == 3:
        Ac = P.A if method == "me" else (P.A - np.eye(P.nstates)) / H_S
        damp = float(np.max(np.abs(Ac[np.ix_(iv, iv)])))
        if damp > 1.0:
            notes.append(f"the plant has damping at rest (velocity block of A up to {damp:.3g} 1/s): friction "
                         "linearized at w = 0 (a smoothed Coulomb law has its steepest slope there), so the margins "
                         "hold for small motions only; try --param friction_on=0 for the loop without it")
    if P.nstates > 6:
        notes.append(f"the plant has {P.nstates} states ({', '.join(P.state_labels[6:])} beyond x, v), all in the loop")
    if res["poles_set_aside"]:
        quiet = [a for a in res["poles_set_aside"] if not a["decides_verdict"]]
        loud = [a for a in res["poles_set_aside"] if a["decides_verdict"]]
        if quiet:
            names = sorted({s for a in quiet for s in a["states"]})
            notes.append(f"{len(quiet)} pole(s) set aside, of states no input reaches or no output sees "
                         f"({', '.join(names)}): inside the unit circle or a constant nothing moves, they do not "
                         "decide the verdict")
        if loud:
            names = sorted({s for a in loud for s in a["states"]})
            notes.append(f"{len(loud)} hidden pole(s) on or outside the unit circle (largest |z| "
                         f"{max(abs(complex(*a['pole'])) for a in loud):.6g}, states {', '.join(names)}): no input "
                         "reaches or no output sees them, but such a state still diverges (internal stability), so "
                         "they decide the verdict")
    if res.get("delay_margin_samples") == 100:
        notes.append("delay margin: still stable with 100 extra samples (10 ms), the largest checked")
    res.update({
        "controller": controller, "gains": lc.gains, "controller_model": lc.kind,
        "at": X.tolist(),
        "plant": {"argument": plant, "path": path, "method": method,
                  "linearization": ("Model Exchange directional derivatives, ZOH at 1e-4 s" if method == "me" else
                                    "CS finite differences through saved FMU states, one 1e-4 s step"),
                  "states": list(P.state_labels), "state_source": info.get("state_source"),
                  "states_left_out": info.get("unreached", []),
                  "x_output": info.get("x_output"), "static_torque_Nm": info["tau0"].tolist(),
                  "static_residual": info.get("static_residual"),
                  "quantizer": ("bypassed for the linearization (quantization_on = 0)"
                                if info.get("quantizer_bypassed") else "none"),
                  "parameters_set": parse_params(params), "payload_kg": payload_kg, "dq_dx_vs_model_rel": dev},
        "delay_samples": delay,
        "timing": ("tau_k from q(t_k) held over [t_k, t_k+1]" if delay == 0 else
                   f"tau_k from q(t_k) applied over [t_k+{delay}, t_k+{delay + 1}]"),
        "notes": notes,
        "cross_check": None,
        "theorem1": None,
    })
    if cross_check and _has_both_routes(path):
        res["cross_check"] = route_check(path, X, params, method, payload_kg, controller, gains, delay, geo, res,
                                         info["tau0"])
    if cross_check and lc.kind != "zero":
        from r4cosim.stability.controller_check import check_controller
        res["controller_check"] = check_controller(controller, gains, X, lc, info)
        if not res["controller_check"]["agrees"]:
            notes.append(f"the linear controller model differs from the host's controller step by "
                         f"{res['controller_check']['max_rel_difference']:.3g} (relative, "
                         f"{res['controller_check']['worst']['input']}, lag {res['controller_check']['worst']['lag']}): "
                         "the verdict's controller is not quite the host's")
    if theorem:
        res["theorem1"] = theorem_for(ctrl, controller, lc, path, params, gains, payload_kg, geo, X)
    if verify:
        from r4cosim.stability.verify import verify as _verify
        res["verification"] = _verify(res, P, Pd, lc, info, path, params, gains, payload_kg, delay)
    return res


def theorem_for(ctrl, controller, lc, path, params, gains, payload_kg, geo, X, runs=True, b_gains=True):
    """Theorem 1 for the adaptive law (conditions, and its conclusion on runs), also at a Kpc for
    which condition (b) holds (``at_gains_where_b_holds``); not applicable to other laws."""
    from r4cosim.controllers.adaptive import DualSpaceAdaptive
    if not isinstance(ctrl, DualSpaceAdaptive):
        return thm.not_applicable(controller)
    Mtot, Itot = _plant_mass(path, params)
    Mtot += payload_kg
    g = lc.gains
    trajs = thm.paper_trajectories()
    t = _theorem_at(g, gains, controller, path, params, payload_kg, geo, X, Mtot, Itot, trajs, runs)
    if runs and b_gains:
        # the paper's Kpc fails (b); twice the largest Kpc it needs gives a level set of V, so
        # the user sees a bound that is one beside the paper's gains (everything else the same)
        need = max([t["condition_b_at"]["needs_Kpc_above"]] +
                   [v["condition_b"]["needs_Kpc_above"] for v in t["trajectories"].values()])
        if g["Kp"] <= need:
            Kp_b = 1000.0 * math.ceil(2 * need / 1000.0)
            gb = dict(gains or {}, Kp=Kp_b)
            tb = _theorem_at(dict(g, Kp=Kp_b), gb, controller, path, params, payload_kg, geo, X, Mtot, Itot,
                             trajs, runs)
            tb["why_these_gains"] = (f"Kpc = {Kp_b:g} N/m, twice the largest lambda0^2 lambda_max(Meq) over the rest "
                                     f"point and the trajectories ({need:.0f} N/m), the other gains as given: condition "
                                     "(b) holds, so the conclusion gives a bound")
            t["at_gains_where_b_holds"] = tb
    return t


def _theorem_at(g, gains, controller, path, params, payload_kg, geo, X, Mtot, Itot, trajs, runs):
    t = thm.theorem1(Kp=g["Kp"], Kd=g["Kd"], lambda0=g["lambda0"], Mtot=Mtot, Itot=Itot, geo=geo, at=X,
                     trajectories=trajs)
    if not runs:
        return t
    from r4cosim.host.run import run
    results = {name: run(tr, controller, plant=path, params=params, gains=gains, payload_kg=payload_kg)
               for name, tr in trajs.items()}
    c = thm.conclusion(t, results, trajs, g["lambda0"], geo, Mtot=Mtot, Itot=Itot)
    for name, v in c.items():
        t["trajectories"][name]["conclusion"] = v
    done = {k: v for k, v in c.items() if v.get("evaluated")}
    bounded = {k: v for k, v in done.items() if v["residual_bound_m"] is not None}
    name = min(bounded, key=lambda k: bounded[k]["residual_bound_m"]) if bounded else None
    w = bounded.get(name)
    t["residual_bound"] = w["residual_bound_m"] if w else None
    t["residual_bound_on"] = name
    t["residual_bound_why"] = None if w else (
        "; ".join(f"{k}: {v['why']}" for k, v in done.items()) or "no run completed")
    t["measured_tracking_error_m"] = w["tracking_error_peak_m"] if w else None
    t["bound_holds"] = all(v["holds"] for v in bounded.values()) if bounded else None
    t["bound_factor"] = w["factor"] if w else None
    balls = {k: v["ball_radius_SI"] for k, v in done.items() if v["ball_radius_SI"] is not None}
    t["ball_radius_SI"] = min(balls.values()) if balls else None
    t["ball_radius_on"] = min(balls, key=balls.get) if balls else None
    t["conclusion_definition"] = (
        "ball_radius_SI = sqrt(1 + lambda^2) d_max / (lambda lambda_min(Q)): outside this ball of e_ss = [ec (m); "
        "ec_dot (m/s)] dV/dt < 0 (eq. 39), in SI numbers. residual_bound (m) = ball_radius_SI sqrt(lambda_max(P) / "
        "lambda_min(P)), P of eq. 31: the level set of V the error ends in; only where conditions (a) and (b) hold. "
        "d(t) = eq. 25's term plus what the plant does beyond eq. 1 (the residual of eq. 19 along the run), from the "
        "run of each trajectory on this plant; measured: max |Xd - X| over the metric window; the O(1/gamma_s) term "
        "of eq. 40 left out. Eq. 15 / 40 bound ||e_ss||^2 linearly in d_max, eq. 39 gives ||e_ss|| linear in d_max: "
        "eq. 39's form is evaluated")
    return t
