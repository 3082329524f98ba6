"""``r4 reproduce``: the paper's experiments on a chosen plant, beside the paper's tables.

Writes into the output folder:

* ``results.json``: ``{"cells": [...]}``, one cell per (experiment, controller) with the ids of
  paper_results.json where the paper has the cell, plus cells of our own;
* ``report.md``: per paper table our numbers beside the paper's, each qualitative claim of the
  paper marked reproduced or not with the measured ratio, and what limits the errors;
* ``fig*.png``: tracking errors, torques, torque-speed with the envelope, the 100 G acceleration,
  the adaptive estimates and the payload-schedule case.
"""

import json
import os
import sys
import time
from importlib import resources

import numpy as np

from r4cosim.host import trajectories as trj
from r4cosim.host.errors import ConfigError
from r4cosim.host.plant import resolve_plant
from r4cosim.host.run import run, _jsonable, parse_param_values

__all__ = ["reproduce", "CELLS", "paper_results"]

FF625 = {"Kffc": 0.625}
FF825 = {"Kffc": 0.825}

# (experiment id, controller id, trajectory, t_move, payload kg, controller, gains, extra)
# The first block is the paper's own cells (ids of paper_results.json); the rest are ours.
CELLS = [
    ("spiral-20g", "cartesian_pid", "spiral", None, 0.0, "pid", {}, {}),
    ("spiral-20g", "dual_space_ff", "spiral", None, 0.0, "ff", FF625, {}),
    ("vertical-100g", "dual_space_ff", "vertical", None, 0.0, "ff", FF625, {}),
    ("pnp-30g-noload", "dual_space_ff_Kffc_0.625", "pick_and_place", 0.08, 0.0, "ff", FF625, {}),
    ("pnp-30g-noload", "dual_space_ff_Kffc_0.825", "pick_and_place", 0.08, 0.0, "ff", FF825, {}),
    ("pnp-30g-noload", "dual_space_adaptive", "pick_and_place", 0.08, 0.0, "adaptive", {}, {}),
    ("pnp-20g-load200g", "dual_space_ff_Kffc_0.625", "pick_and_place", 0.1, 0.2, "ff", FF625, {}),
    ("pnp-20g-load200g", "dual_space_ff_Kffc_0.825", "pick_and_place", 0.1, 0.2, "ff", FF825, {}),
    ("pnp-20g-load200g", "dual_space_adaptive", "pick_and_place", 0.1, 0.2, "adaptive", {}, {}),
    # ours: the adaptive estimates of Figs. 30-33 at the other move times
    ("pnp-8g-load200g", "dual_space_adaptive", "pick_and_place", 0.15, 0.2, "adaptive", {}, {}),
    ("pnp-12.5g-load200g", "dual_space_adaptive", "pick_and_place", 0.125, 0.2, "adaptive", {}, {}),
    ("pnp-12.5g-noload", "dual_space_adaptive", "pick_and_place", 0.125, 0.0, "adaptive", {}, {}),
    ("pnp-20g-noload", "dual_space_adaptive", "pick_and_place", 0.1, 0.0, "adaptive", {}, {}),
    # ours: Itot_hat(0) = 0.009 instead of the plant's own 0.012 (R4_PAPER.md 4.3)
    ("pnp-30g-noload", "dual_space_adaptive_Itot0_0.009", "pick_and_place", 0.08, 0.0, "adaptive",
     {"theta0": (0.725, 0.009)}, {}),
    ("pnp-20g-load200g", "dual_space_adaptive_Itot0_0.009", "pick_and_place", 0.1, 0.2, "adaptive",
     {"theta0": (0.725, 0.009)}, {}),
    # ours: the payload attached at each pick point and released at each place point
    ("pnp-20g-schedule200g", "dual_space_ff_Kffc_0.625", "pick_and_place", 0.1, 0.0, "ff", FF625, {"schedule": 0.2}),
    ("pnp-20g-schedule200g", "dual_space_ff_Kffc_0.825", "pick_and_place", 0.1, 0.0, "ff", FF825, {"schedule": 0.2}),
    ("pnp-20g-schedule200g", "dual_space_adaptive", "pick_and_place", 0.1, 0.0, "adaptive", {}, {"schedule": 0.2}),
    # ours: feedforward evaluated at mid-step (an addition, not the paper's form)
    ("spiral-20g", "dual_space_ff_midstep", "spiral", None, 0.0, "ff", {**FF625, "midstep": 1.0}, {}),
    ("pnp-30g-noload", "dual_space_ff_Kffc_0.625_midstep", "pick_and_place", 0.08, 0.0, "ff",
     {**FF625, "midstep": 1.0}, {}),
]


#: Sec. II-C / Fig. 4 demonstration: the high-fidelity plant with only its built-geometry errors on
#: (sub-millimetre arm and forearm lengths, base radius, encoder zeros), the plate held off-centre
SEC2C_PLANT = "highfidelity"
SEC2C_PARAMS = {"gravity_on": 0, "rod_forearms": 0, "friction_on": 0, "drive_on": 0, "quantization_on": 0,
                "geometry_errors_on": 1}
SEC2C_HOLD_X = (0.1, 0.1, -0.55)
SEC2C_HOLD_S = 5.0


def internal_torque_demo(hold_s=SEC2C_HOLD_S, X=SEC2C_HOLD_X, plant=SEC2C_PLANT, params=None, every=100):
    """Joint-space PID against Cartesian PID holding X on a plant whose geometry differs from the
    controllers' model: the internal torque (the part of tau in the null space of Jm^T, which moves
    nothing) of each, every ``every`` samples. Returns {controller: {"t", "tau_internal", "run"}}."""
    from r4cosim.controllers.kinematics import internal_torque, jacobian
    h = 1e-4
    t = np.arange(int(round(hold_s / h)) + 1) * h
    Xd = np.tile(np.asarray(X, float), (t.size, 1))
    Z = np.zeros_like(Xd)
    traj = trj.Trajectory("hold", t, Xd, Z, Z.copy(), (0.0, hold_s), info={"hold_at_m": list(X)})
    out = {}
    for c in ("joint-pid", "pid"):
        r = run(traj, c, plant=plant, params=dict(SEC2C_PARAMS if params is None else params))
        idx = np.arange(0, r.steps, every)
        ti = np.array([internal_torque(jacobian(r.X[k]), r.tau_cmd[k]) for k in idx])
        out[c] = {"t": r.t[idx], "tau_internal": ti, "run": r}
    return out


def paper_results():
    with resources.files("r4cosim").joinpath("data/paper_results.json").open("r", encoding="utf-8") as f:
        return json.load(f)


def _plant_masses(path, params):
    """The plant's true Mtot (kg, no payload) and Itot from its parameters, when it has them."""
    from fmpy import read_model_description
    md = read_model_description(path, validate=False)
    start = {v.name: v.start for v in md.modelVariables if v.causality == "parameter"}
    start.update({k: v for k, v in params.items()})
    try:
        Mtot = float(start["M_plate"]) + 2.0 * float(start["M_forearm"])
        Itot = float(start["I_act"]) + float(start["I_arm"])
        return Mtot, Itot
    except (KeyError, TypeError, ValueError):
        return None, None


def _model_name(path):
    from fmpy import read_model_description
    return read_model_description(path, validate=False).modelName


def _value_at(r, name, t):
    i = int(np.clip(np.searchsorted(r.t, t), 0, r.steps - 1))
    return float(r.signals[name][i])


def reproduce(plant="simplified", out="r4_results", params=None, progress=True, figures=True,
              compare_with="simplified"):
    """Run every cell of :data:`CELLS` on ``plant``; write results.json, report.md and figures.

    Returns the results dict. ``params`` are plant parameters (NAME=VALUE) for every run. When
    ``plant`` is another plant than ``compare_with`` (default: the simplified plant), the cells
    also run on ``compare_with`` (no figures) and the report puts both plants beside the paper.
    """
    t_wall = time.perf_counter()
    os.makedirs(out, exist_ok=True)
    if not os.access(out, os.W_OK):
        raise ConfigError(f"output folder '{out}' cannot be written: choose another --out")
    pvals = parse_param_values(params)
    path = resolve_plant(plant)
    paper = {e["id"]: e for e in paper_results()["experiments"]}
    cells, runs, Mtot0, Itot0, elapsed = _run_cells(path, pvals, progress)
    other = None
    if compare_with and compare_with != plant:
        opath = resolve_plant(compare_with)
        if _model_name(opath) != _model_name(path):
            ocells, oruns, oM, oI, _ = _run_cells(opath, {}, progress, label=f"({compare_with}) ")
            other = {"plant": {"argument": compare_with, "path": opath, "Mtot_kg": oM, "Itot_kg_m2": oI},
                     "cells": ocells, "claims": evaluate_claims(ocells, oruns, oM, oI)}
    claims = evaluate_claims(cells, runs, Mtot0, Itot0)
    demo = None
    try:
        demo = internal_torque_demo()
    except Exception as e:  # noqa: BLE001 - a plant without the geometry parameters: say so, go on
        claims.append({"id": "sec2c_internal_torque", "claim": "Sec. II-C: joint-space PID internal torque grows",
                       "evaluated": False, "reproduced": False, "check": None, "measured": None, "paper": None,
                       "note": f"not evaluated: {e}"})
    if demo is not None:
        j, c = demo["joint-pid"]["tau_internal"], demo["pid"]["tau_internal"]
        growth = float(abs(j[-1] - j[0]))
        cart = float(np.max(np.abs(c)))
        ok = demo["joint-pid"]["run"].completed and demo["pid"]["run"].completed
        claims.append({"id": "sec2c_internal_torque",
                       "claim": "Sec. II-C / Fig. 4: with the built geometry off the model, the joint-space PID's "
                                "integrals fight (internal torque grows); the Cartesian PID's do not",
                       "evaluated": ok, "reproduced": ok and growth > 10 * cart, "check": None,
                       "measured": {"joint_pid_internal_torque_start_Nm": float(j[0]),
                                    "joint_pid_internal_torque_end_Nm": float(j[-1]),
                                    "joint_pid_growth_Nm_per_s": growth / SEC2C_HOLD_S,
                                    "cartesian_pid_max_internal_torque_Nm": cart},
                       "paper": None,
                       "note": f"plate held at {SEC2C_HOLD_X} m for {SEC2C_HOLD_S} s on the high-fidelity plant with "
                               "only its geometry errors on; internal torque = tau along the null vector of Jm^T"})
    results = {"plant": {"argument": plant, "path": path, "Mtot_kg": Mtot0, "Itot_kg_m2": Itot0,
                         "parameters_set": pvals},
               "cells": cells, "claims": claims, "elapsed_s": elapsed}
    if other is not None:
        results["compared_with"] = other
    with open(os.path.join(out, "results.json"), "w", encoding="utf-8") as f:
        json.dump(_jsonable(results), f, indent=1)
    figs = write_figures(runs, out) if figures else []
    if figures and demo is not None:
        from r4cosim import figures as F
        figs.append(F.plot_internal_torque({"joint-space PID": demo["joint-pid"], "Cartesian PID": demo["pid"]},
                                           os.path.join(out, "fig04_internal_torque.png"),
                                           "Sec. II-C: internal torque with the built geometry off the model"))
    with open(os.path.join(out, "report.md"), "w", encoding="utf-8") as f:
        f.write(render_report(results, paper, figs))
    results["figures"] = figs
    results["wall_time_s"] = time.perf_counter() - t_wall
    return results


def _run_cells(path, pvals, progress, label=""):
    """Every cell of CELLS on one plant: (cells, runs, Mtot0, Itot0, elapsed_s)."""
    Mtot0, Itot0 = _plant_masses(path, pvals)
    paper = {e["id"]: e for e in paper_results()["experiments"]}
    t0 = time.perf_counter()
    runs, cells = {}, []
    tty = sys.stderr.isatty()
    for n, (exp, cid, traj, tm, payload, ctrl, gains, extra) in enumerate(CELLS, start=1):
        if progress:
            # one line per run when stderr is a file or a pipe, an updating line on a terminal
            print(f"{chr(13) if tty else ''}{label}[{n:2d}/{len(CELLS)}] {exp} / {cid}".ljust(78),
                  end="" if tty else "\n", file=sys.stderr, flush=True)
        r = run(traj, ctrl, plant=path, payload_kg=payload, t_move=tm, gains=gains, params=dict(pvals),
                payload_schedule_kg=extra.get("schedule"))
        r.metadata["plant_Mtot_kg"] = Mtot0
        runs[(exp, cid)] = r
        m = dict(r.metrics)
        if "Mtot_hat" in r.signals and tm is not None and r.completed:
            t1 = r.metadata["trajectory"]["window_s"][0] + tm      # the first stop point
            m["theta_hat_end_of_first_move"] = [_value_at(r, "Mtot_hat", t1), _value_at(r, "Itot_hat", t1)]
        cell = {"experiment": exp, "controller": cid, "paper_cell": exp in paper and cid in paper[exp]["results"],
                "trajectory": r.metadata["trajectory"], "payload_kg": payload,
                "controller_gains": r.metadata["controller"]["gains"],
                "completed": r.completed, "status": r.status, "metrics": m,
                "true_Mtot_kg": None if Mtot0 is None else Mtot0 + payload, "true_Itot_kg_m2": Itot0,
                "realtime_factor": r.summary()["realtime_factor"]}
        if extra.get("schedule") is not None:
            cell["payload_schedule_kg"] = extra["schedule"]
        if cell["paper_cell"]:
            cell["paper"] = paper[exp]["results"][cid]
        cells.append(cell)
    if progress and tty:
        print("\r" + " " * 78 + "\r", end="", file=sys.stderr, flush=True)
    return cells, runs, Mtot0, Itot0, time.perf_counter() - t0


def _cell(cells, exp, cid):
    for c in cells:
        if c["experiment"] == exp and c["controller"] == cid:
            return c
    raise KeyError((exp, cid))


def _rmse(cells, exp, cid):
    return _cell(cells, exp, cid)["metrics"].get("rmse_mm", float("nan"))


def _envelope_use(r, tau_peak=127.0, w_corner=28.797932657906436, w_max=57.59586531581287):
    """Largest |tau_applied| / available torque at the same speed (1 = on the envelope)."""
    w, tau = r.w, r.tau_applied
    if not np.all(np.isfinite(w)):
        return None
    motoring = tau * w > 0
    aw = np.abs(w)
    avail = np.where(motoring, np.clip(tau_peak * (w_max - aw) / (w_max - w_corner), 0.0, tau_peak), tau_peak)
    with np.errstate(divide="ignore", invalid="ignore"):
        use = np.where(avail > 1e-9, np.abs(tau) / avail, np.where(np.abs(tau) > 1e-9, np.inf, 0.0))
    return [float(v) for v in use.max(axis=0)]


def evaluate_claims(cells, runs, Mtot0, Itot0):
    """Each qualitative claim of R4_PAPER.md section 7, measured.

    ``reproduced`` tests the direction the paper states (this plant's errors are not the
    robot's); ``check`` is the product's stricter acceptance threshold where the issue sets one.
    A claim that involves a run that did not complete is not evaluated.
    """
    C = []
    done = {(c["experiment"], c["controller"]): c["completed"] for c in cells}

    def claim(cid, text, used, ok, measured, paper=None, check=None, note=""):
        failed = [f"{e} / {k}" for e, k in used if not done.get((e, k), False)]
        C.append({"id": cid, "claim": text, "evaluated": not failed, "reproduced": bool(ok) and not failed,
                  "check": None if check is None else {"rule": check[0], "passed": bool(check[1]) and not failed},
                  "measured": measured, "paper": paper,
                  "note": note if not failed else f"not evaluated: incomplete run(s) {', '.join(failed)}"})

    S, N, L = "spiral-20g", "pnp-30g-noload", "pnp-20g-load200g"
    pid, ff = _rmse(cells, S, "cartesian_pid"), _rmse(cells, S, "dual_space_ff")
    p2p = lambda c: _cell(cells, S, c)["metrics"]["peak_to_peak_xy_mm"]  # noqa: E731
    claim("spiral_ff_beats_pid", "FF beats the Cartesian PID on the spiral (paper: by 64 % in RMSE, 60 % in peak-to-peak)",
          [(S, "cartesian_pid"), (S, "dual_space_ff")], ff < pid,
          {"ff_over_pid": ff / pid, "improvement_rmse": 1 - ff / pid,
           "improvement_peak_to_peak": 1 - p2p("dual_space_ff") / p2p("cartesian_pid")},
          {"improvement_rmse": 0.64, "improvement_peak_to_peak": 0.60}, ("FF RMSE <= 0.5 x PID", ff <= 0.5 * pid))
    a, b = _rmse(cells, N, "dual_space_ff_Kffc_0.625"), _rmse(cells, N, "dual_space_ff_Kffc_0.825")
    claim("noload_mistuned_ff_degrades", "No load, 30 G: FF with Kffc 0.825 (not retuned) is worse than with 0.625",
          [(N, "dual_space_ff_Kffc_0.625"), (N, "dual_space_ff_Kffc_0.825")], b > a,
          {"ratio_0.825_over_0.625": b / a}, {"ratio": 2.4 / 2.1}, ("ratio >= 1.25", b >= 1.25 * a))
    c, d = _rmse(cells, L, "dual_space_ff_Kffc_0.625"), _rmse(cells, L, "dual_space_ff_Kffc_0.825")
    claim("load_mistuned_ff_degrades", "200 g, 20 G: FF with Kffc 0.625 (not retuned) is worse than with 0.825",
          [(L, "dual_space_ff_Kffc_0.625"), (L, "dual_space_ff_Kffc_0.825")], c > d,
          {"ratio_0.625_over_0.825": c / d}, {"ratio": 2.14 / 1.7}, ("ratio >= 1.25", c >= 1.25 * d))
    ad0, ad1 = _rmse(cells, N, "dual_space_adaptive"), _rmse(cells, L, "dual_space_adaptive")
    claim("adaptive_keeps_performance", "Adaptive, one configuration for both cases, beats the FF that was not retuned",
          [(N, "dual_space_adaptive"), (L, "dual_space_adaptive"), (N, "dual_space_ff_Kffc_0.825"),
           (L, "dual_space_ff_Kffc_0.625")], ad0 < b and ad1 < c,
          {"noload_adaptive_over_mistuned": ad0 / b, "load_adaptive_over_mistuned": ad1 / c},
          {"noload": 1.4 / 2.4, "load": 1.33 / 2.14}, ("both ratios <= 0.5", ad0 <= 0.5 * b and ad1 <= 0.5 * c))
    claim("adaptive_beats_best_ff", "The adaptive controller beats the best-tuned FF in both load cases",
          [(N, "dual_space_adaptive"), (L, "dual_space_adaptive"), (N, "dual_space_ff_Kffc_0.625"),
           (L, "dual_space_ff_Kffc_0.825")], ad0 < a and ad1 < d,
          {"noload_adaptive_over_best": ad0 / a, "load_adaptive_over_best": ad1 / d},
          {"noload": 1.4 / 2.1, "load": 1.33 / 1.7},
          note="not expected on the simplified plant, where the best-tuned FF has an exact model; "
               "the higher-fidelity plant is where it can hold")
    if Mtot0 is not None:
        mh0 = _cell(cells, N, "dual_space_adaptive")["metrics"].get("theta_hat_end_of_first_move", [np.nan])[0]
        mh1 = _cell(cells, L, "dual_space_adaptive")["metrics"].get("theta_hat_end_of_first_move", [np.nan])[0]
        e0, e1 = abs(mh0 - Mtot0) / Mtot0, abs(mh1 - (Mtot0 + 0.2)) / (Mtot0 + 0.2)
        claim("mtot_converges_first_move", "With load, Mtot_hat has converged (within 5 %) before the first stop point",
              [(N, "dual_space_adaptive"), (L, "dual_space_adaptive")], e1 <= 0.05,
              {"load_Mtot_hat": mh1, "true_load": Mtot0 + 0.2, "rel_err_load": e1,
               "noload_Mtot_hat": mh0, "true_noload": Mtot0, "rel_err_noload": e0},
              {"load": 0.825, "noload": 0.625}, ("both within 5 %", e0 <= 0.05 and e1 <= 0.05),
              note="the plant's Mtot here is M_plate + 2 M_forearm (+ payload), the lumped mass of eq. 1")
    ranges, settled_I, used = {}, {}, []
    for exp in ("pnp-30g-noload", "pnp-20g-load200g", "pnp-8g-load200g", "pnp-12.5g-load200g", "pnp-12.5g-noload",
                "pnp-20g-noload"):
        m = _cell(cells, exp, "dual_space_adaptive")["metrics"]
        used.append((exp, "dual_space_adaptive"))
        ranges[exp] = m.get("theta_hat_range", {}).get("Itot_hat")
        settled_I[exp] = m.get("theta_hat_settled", [np.nan, np.nan])[1]
    vals = [v for v in settled_I.values() if np.isfinite(v)]
    spread = (max(vals) - min(vals)) if vals else float("nan")
    claim("itot_barely_reacts", "Itot_hat barely reacts to the payload", used, spread < 0.1 * 0.012,
          {"settled_spread": spread, "Itot_hat_ranges": ranges},
          note="Itot_hat(0) = 0.012 equals the simplified plant's Itot, so this holds by construction there "
               "(see the Itot0 = 0.009 cells); the projection keeps Itot_hat in [0.006, 0.018] +- delta by design")
    V = "vertical-100g"
    v = _cell(cells, V, "dual_space_ff")["metrics"]
    use = _envelope_use(runs[(V, "dual_space_ff")])
    frac = v["tau_peak_fraction"]
    share = (max(frac) - min(frac)) / max(frac) if max(frac) > 0 else float("nan")
    claim("100g_motors_share_load", "At 100 G all four motors share the load and approach their torque-speed limits",
          [(V, "dual_space_ff")], use is not None and min(use) >= 0.5 and share < 0.2,
          {"envelope_use": use, "tau_peak_fraction": frac, "speed_peak_rpm": v.get("speed_peak_rpm"),
           "clipped_steps": v["clipped_steps"]},
          note="envelope_use = max |tau| / torque available at the same speed; on a symmetric plant the four "
               "motors share a vertical motion equally by construction")
    pk_cells = [(c["experiment"], c["controller"]) for c in cells if c["experiment"].startswith("pnp")]
    pk = max(max(c["metrics"].get("tau_peak_fraction", [np.nan])) for c in cells if c["experiment"].startswith("pnp"))
    claim("pnp_below_half_peak", "In the pick-and-place runs no motor reaches 50 % of its peak torque",
          pk_cells, pk < 0.5, {"max_tau_peak_fraction": pk}, {"below": 0.5})
    P = "pnp-20g-schedule200g"
    s625, s825 = _rmse(cells, P, "dual_space_ff_Kffc_0.625"), _rmse(cells, P, "dual_space_ff_Kffc_0.825")
    sad = _rmse(cells, P, "dual_space_adaptive")
    claim("schedule_adaptive_wins", "Payload schedule (ours): the adaptive controller beats FF with either fixed Kffc",
          [(P, "dual_space_ff_Kffc_0.625"), (P, "dual_space_ff_Kffc_0.825"), (P, "dual_space_adaptive")],
          sad < min(s625, s825), {"adaptive_over_ff625": sad / s625, "adaptive_over_ff825": sad / s825})
    return C


def _fmt(x, nd=3):
    if x is None:
        return "-"
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(_fmt(v, nd) for v in x) + "]"
    if isinstance(x, float):
        return f"{x:.{nd}g}" if abs(x) < 1e-2 and x != 0 else f"{x:.{nd}f}"
    return str(x)


TABLES = [
    ("Table VI: spiral, 20 G", "spiral-20g", ["cartesian_pid", "dual_space_ff", "dual_space_ff_midstep"]),
    ("Sec. V-C: 100 G vertical", "vertical-100g", ["dual_space_ff"]),
    ("Tables VII and IX: pick-and-place, no load, 30 G (t_move 0.08 s)", "pnp-30g-noload",
     ["dual_space_ff_Kffc_0.625", "dual_space_ff_Kffc_0.825", "dual_space_adaptive", "dual_space_adaptive_Itot0_0.009",
      "dual_space_ff_Kffc_0.625_midstep"]),
    ("Tables VII and VIII: pick-and-place, 200 g, 20 G (t_move 0.1 s)", "pnp-20g-load200g",
     ["dual_space_ff_Kffc_0.625", "dual_space_ff_Kffc_0.825", "dual_space_adaptive", "dual_space_adaptive_Itot0_0.009"]),
    ("Ours: payload attached at each pick, released at each place (t_move 0.1 s, 200 g)", "pnp-20g-schedule200g",
     ["dual_space_ff_Kffc_0.625", "dual_space_ff_Kffc_0.825", "dual_space_adaptive"]),
]


def render_report(results, paper, figs):
    cells = results["cells"]
    L = ["# r4 reproduce: the paper's experiments on our plant", "",
         f"Plant: `{results['plant']['path']}` (argument `{results['plant']['argument']}`), "
         f"Mtot = {_fmt(results['plant']['Mtot_kg'])} kg without payload, Itot = {_fmt(results['plant']['Itot_kg_m2'])} kg m^2.",
         f"{len(cells)} runs in {results['elapsed_s']:.1f} s. Errors are e = Xd - X of the plate's true position, "
         "RMSE by eqs. 45-46 over the experiment window (spiral and vertical [3, 18] s, pick-and-place the moves).",
         "Paper numbers are the real robot's (paper_results.json).", ""]
    L += ["## Summary of the paper's claims", "",
          "*reproduced*: the direction the paper states holds on this plant; *check*: the product's stricter "
          "threshold on this plant, where one is set.", "",
          "| claim | reproduced | check | measured | paper |", "|---|---|---|---|---|"]
    for c in results["claims"]:
        rep = "yes" if c["reproduced"] else ("not evaluated" if not c["evaluated"] else "no")
        chk = "-" if c["check"] is None else f"{c['check']['rule']}: {'pass' if c['check']['passed'] else 'FAIL'}"
        L.append(f"| {c['claim']} | {rep} | {chk} | {_fmt_dict(c['measured'])} | {_fmt_dict(c['paper'])} |")
    L.append("")
    for c in results["claims"]:
        if c["note"]:
            L.append(f"- *{c['id']}*: {c['note']}.")
    L.append("")
    for title, exp, cids in TABLES:
        L += [f"## {title}", "", "| controller | RMSE ours (mm) | RMSE paper (mm) | x-y peaks ours (mm) | x-y peaks paper | "
              "z peaks ours (mm) | z peaks paper | peak torque (% of 127 N.m) | Mtot_hat end of 1st move / settled |",
              "|---|---|---|---|---|---|---|---|---|"]
        for cid in cids:
            try:
                c = _cell(cells, exp, cid)
            except KeyError:
                continue
            m = c["metrics"]
            p = c.get("paper", {})
            th = m.get("theta_hat_end_of_first_move")
            ths = m.get("theta_hat_settled")
            est = f"{th[0]:.3f} / {ths[0]:.3f}" if th and ths else "-"
            L.append(f"| {cid} | {m['rmse_mm']:.4g} | {_fmt(p.get('rmse_mm'))} | {_fmt(m['peaks_xy_mm'])} | "
                     f"{_fmt(p.get('peaks_xy_mm'))} | {_fmt(m['peaks_mm']['z'])} | {_fmt(p.get('peaks_z_mm'))} | "
                     f"{100 * max(m['tau_peak_fraction']):.0f} | {est} |")
        L.append("")
    v = _cell(cells, "vertical-100g", "dual_space_ff")["metrics"]
    L += ["## 100 G: torques and speeds", "",
          f"Peak torque per motor {_fmt(v['tau_peak_Nm'])} N.m, peak speed {_fmt(v.get('speed_peak_rpm'))} rpm "
          f"(envelope: 127 N.m to 275 rpm, zero at 550 rpm), clipped steps {v['clipped_steps']}. "
          f"Paper: z error in [-3.31, 3.88] mm; ours {_fmt(v['peaks_mm']['z'])} mm.", ""]
    L += ["## Adaptive estimates at every move time (Figs. 30-33)", "",
          "| experiment | Mtot_hat end of first move | settled Mtot_hat | true Mtot | Itot_hat range | RMSE (mm) |",
          "|---|---|---|---|---|---|"]
    for c in cells:
        if c["controller"] == "dual_space_adaptive" and c["experiment"].startswith("pnp"):
            m = c["metrics"]
            L.append(f"| {c['experiment']}{' (schedule)' if c.get('payload_schedule_kg') else ''} | "
                     f"{m['theta_hat_end_of_first_move'][0]:.4f} | {m['theta_hat_settled'][0]:.4f} | "
                     f"{_fmt(c['true_Mtot_kg'])} | {_fmt(m['theta_hat_range']['Itot_hat'], 4)} | {m['rmse_mm']:.4g} |")
    if "compared_with" in results:
        from r4cosim.plants_report import compare_plants
        o = results["compared_with"]
        L += ["", compare_plants({results["plant"]["argument"]: results, o["plant"]["argument"]: o}, paper)]
    L += ["", "## What limits the errors on this plant", "",
          _limits_text(cells, results["plant"]), "", "## Figures", ""]
    L += [f"- `{os.path.basename(f)}`" for f in figs]
    L.append("")
    return "\n".join(L)


def _fmt_dict(d):
    if not d:
        return "-"
    return "; ".join(f"{k} {_fmt(v)}" for k, v in d.items() if not isinstance(v, dict))


def _limits_text(cells, plant):
    ff = _rmse(cells, "spiral-20g", "dual_space_ff")
    mid = _rmse(cells, "spiral-20g", "dual_space_ff_midstep")
    a = _rmse(cells, "pnp-30g-noload", "dual_space_ff_Kffc_0.625")
    amid = _rmse(cells, "pnp-30g-noload", "dual_space_ff_Kffc_0.625_midstep")
    if _model_name(plant["path"]) != "R4Simplified":   # the exact-model argument holds for eq. 1 only
        return (f"On this plant the feedforward's model (eq. 1 with Kffc, Kffa) is no longer exact: the errors come from "
                f"what eq. 1 leaves out (for our high-fidelity plant: gravity, the forearms' rod inertia, joint "
                f"friction, the built geometry's errors, the drive's lag and back-EMF, encoder quantization; its "
                f"README has each effect's share). The zero-order hold's part is what the mid-step option removes: "
                f"spiral FF {ff:.4g} -> {mid:.4g} mm, 30 G pick-and-place {a:.4g} -> {amid:.4g} mm. The Cartesian PID "
                f"with Table III's gains read as SI stays about four times the robot's spiral error on every plant we "
                f"have; fmu/models/R4HighFidelity/README.md gives the evidence that the robot's gains act about four "
                f"times stiffer than the SI reading (a gain scale), not an effect of the plant.")
    return (f"With Kffc equal to the plant's Mtot the feedforward has an exact model of the simplified plant (eq. 1 "
            f"is the plant), so its residual error comes from the discrete implementation only: the torque is held "
            f"over each 0.1 ms period (zero-order hold) while the desired acceleration changes, and the derivative is a "
            f"backward difference. Evaluating the feedforward at mid-step (an option, not the paper's form) takes the "
            f"spiral RMSE from {ff:.4g} mm to {mid:.4g} mm and the 30 G pick-and-place from {a:.4g} mm to {amid:.4g} mm: "
            f"the hold is most of the residual. The real robot's FF errors are 10 to 50 times larger because of what "
            f"this plant leaves out (friction, forearm inertia, gravity, geometric errors, drive dynamics, encoder "
            f"quantization): the higher-fidelity plant is where absolute errors become comparable. The Cartesian PID, "
            f"with Table III's gains read as SI, gives about four times the robot's spiral error on this plant "
            f"(R4_PAPER.md 5c).")


def write_figures(runs, out):
    from r4cosim import figures as F
    g = lambda e, c: runs[(e, c)]  # noqa: E731
    p = lambda name: os.path.join(out, name)  # noqa: E731
    figs = []
    sp_pid, sp_ff = g("spiral-20g", "cartesian_pid"), g("spiral-20g", "dual_space_ff")
    figs.append(F.plot_errors({"Cartesian PID": sp_pid, "dual-space FF": sp_ff}, p("fig13_spiral_errors.png"),
                              "Spiral 20 G: tracking errors (Fig. 13)"))
    figs.append(F.plot_errors({"dual-space FF": sp_ff, "FF at mid-step (ours)": g("spiral-20g", "dual_space_ff_midstep")},
                              p("fig13b_spiral_ff_errors_crest.png"), "Spiral: FF errors near the crest", zoom=(10.4, 10.6)))
    figs.append(F.plot_torques(sp_ff, p("fig14_spiral_torques.png"), "Spiral 20 G, FF: torques (Fig. 14)", zoom=(10.3, 10.7)))
    vert = g("vertical-100g", "dual_space_ff")
    figs.append(F.plot_torques(vert, p("fig17_vertical_torques.png"), "100 G vertical, FF: torques (Fig. 17)", zoom=(10.4, 10.6)))
    figs.append(F.plot_torque_speed(vert, p("fig19_torque_speed.png"), "100 G: torque against speed, with the envelope (Fig. 19)"))
    tv = trj.vertical()
    figs.append(F.plot_acceleration(vert, p("fig20_vertical_acceleration.png"), "100 G: plate acceleration (Fig. 20)",
                                    zoom=(10.4, 10.6), a_desired=tv.Xd_ddot[:, 2]))
    n0, n1 = "pnp-30g-noload", "pnp-20g-load200g"
    figs.append(F.plot_errors({"FF Kffc 0.625": g(n0, "dual_space_ff_Kffc_0.625"), "FF Kffc 0.825": g(n0, "dual_space_ff_Kffc_0.825")},
                              p("fig21_pnp_noload_ff_errors.png"), "P&P no load, 30 G: FF errors (Fig. 21)"))
    figs.append(F.plot_errors({"FF Kffc 0.625": g(n1, "dual_space_ff_Kffc_0.625"), "FF Kffc 0.825": g(n1, "dual_space_ff_Kffc_0.825")},
                              p("fig22_pnp_load_ff_errors.png"), "P&P 200 g, 20 G: FF errors (Fig. 22)"))
    figs.append(F.plot_torques(g(n1, "dual_space_ff_Kffc_0.825"), p("fig23_pnp_load_ff_torques.png"),
                               "P&P 200 g, 20 G, FF Kffc 0.825: torques (Fig. 23)"))
    figs.append(F.plot_errors({"FF Kffc 0.825": g(n1, "dual_space_ff_Kffc_0.825"), "adaptive": g(n1, "dual_space_adaptive")},
                              p("fig25_pnp_load_adaptive_errors.png"), "P&P 200 g, 20 G: adaptive vs best FF (Fig. 25)"))
    figs.append(F.plot_torques(g(n1, "dual_space_adaptive"), p("fig26_pnp_load_adaptive_torques.png"),
                               "P&P 200 g, 20 G, adaptive: torques (Fig. 26)"))
    figs.append(F.plot_errors({"FF Kffc 0.825 (mistuned)": g(n0, "dual_space_ff_Kffc_0.825"), "adaptive": g(n0, "dual_space_adaptive")},
                              p("fig28_pnp_noload_adaptive_errors.png"), "P&P no load, 30 G: adaptive vs FF (Fig. 28)"))
    figs.append(F.plot_torques(g(n0, "dual_space_adaptive"), p("fig29_pnp_noload_adaptive_torques.png"),
                               "P&P no load, 30 G, adaptive: torques (Fig. 29)"))
    mt = sp_pid.metadata.get("plant_Mtot_kg")
    figs.append(F.plot_estimates({"8 G": g("pnp-8g-load200g", "dual_space_adaptive"),
                                  "12.5 G": g("pnp-12.5g-load200g", "dual_space_adaptive"),
                                  "20 G": g(n1, "dual_space_adaptive")},
                                 p("fig30_31_estimates_load200g.png"), "Adaptive estimates with 200 g (Figs. 30-31)",
                                 {"Mtot": [mt + 0.2] if mt else []}))
    figs.append(F.plot_estimates({"12.5 G": g("pnp-12.5g-noload", "dual_space_adaptive"),
                                  "20 G": g("pnp-20g-noload", "dual_space_adaptive"),
                                  "30 G": g(n0, "dual_space_adaptive")},
                                 p("fig32_33_estimates_noload.png"), "Adaptive estimates without payload (Figs. 32-33)",
                                 {"Mtot": [mt] if mt else []}))
    s = "pnp-20g-schedule200g"
    figs.append(F.plot_payload_schedule({"FF 0.625": g(s, "dual_space_ff_Kffc_0.625"), "FF 0.825": g(s, "dual_space_ff_Kffc_0.825"),
                                         "adaptive": g(s, "dual_space_adaptive")},
                                        p("fig_payload_schedule.png"), "Payload attached at picks, released at places (ours)"))
    return figs
