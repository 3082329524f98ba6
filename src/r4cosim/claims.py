"""The paper's claims, graded on a reproduction's cells: direction, and magnitude where the paper
gives a number.

Every claim gets two grades:

* ``direction`` (also ``reproduced``): the effect the paper states holds on this plant, e.g. the
  mistuned feedforward is worse than the tuned one. Qualitative claims ("approach the limits",
  "barely reacts") are tested against a ``threshold`` stated in the claim and taken from the
  paper's own text and figures (see :data:`THRESHOLDS`);
* ``magnitude``: where the paper gives a number, ``{"quantity", "ours", "paper", "ratio",
  "within_2x"}`` with ratio = ours / paper and within_2x = 0.5 <= ratio <= 2; for a claim over
  two cases (with and without payload) the case farthest from the paper (in log ratio) is the
  top level and both are under ``"cases"``. ``None`` where the paper gives no number.

Errors are graded on the robot's own measurement, ``rmse_mm_measured`` (forward kinematics of
the encoders with the nominal geometry), as the paper's were; ``direction_true_position`` says
whether the direction is the same on the plate's true position.

The estimate claims are graded from several initial estimates theta_hat(0) (:data:`THETA0`),
listed as ``initial_estimates``, and hold only if they hold from each.

Nothing here runs a simulation: :func:`evaluate_claims` reads the cell dicts of
:func:`r4cosim.reproduce.run_cell` (as in ``results.json``).
"""

import math

import numpy as np

__all__ = ["evaluate_claims", "magnitude", "THETA0", "THRESHOLDS", "ADAPTIVE_IDS", "GRADED_METRIC"]

GRADED_METRIC = "rmse_mm_measured"

#: initial estimates theta_hat(0) = (Mtot_hat, Itot_hat) of the estimate claims, with their cell ids:
#: the paper's setting (Itot_hat(0) equals the identified Itot, so Itot claims hold there by
#: construction), Itot_hat(0) a quarter low, and Mtot_hat(0) at the projection's lower bound
#: (below both the no-load and the 200 g mass)
THETA0 = [((0.725, 0.012), "dual_space_adaptive"),
          ((0.725, 0.009), "dual_space_adaptive_Itot0_0.009"),
          ((0.525, 0.012), "dual_space_adaptive_Mtot0_0.525")]
ADAPTIVE_IDS = [cid for _, cid in THETA0]

#: the thresholds of the qualitative claims, with where each number comes from
THRESHOLDS = {
    "mtot_converges_first_move":
        "with 200 g, |Mtot_hat - Mtot| <= 5 % of Mtot at the first stop point, from every initial estimate: the paper's "
        "'a region around 0.825' (Sec. V-F); 5 % (0.041 kg) is a fifth of the 0.2 kg payload the estimate has to find, "
        "and less than half of one 0.1 kg tick of Fig. 30's axis",
    "itot_barely_reacts":
        "from every initial estimate, the settled Itot_hat with 200 g and without differ by less than 0.0012 kg m^2 "
        "(10 % of 0.012): a quarter of one 0.005 kg m^2 tick of Figs. 32-33, where the paper sees 'no significant "
        "effect', and a third of the payload's own relative effect on Mtot (0.2 / 0.625 = 32 %)",
    "vertical_100g_tracks":
        "the 100 G run completes (stable) with a z error peak-to-peak within the robot's, 7.19 mm "
        "([-3.31, 3.88] mm, Sec. V-C, 'acceptable tracking error')",
    "100g_motors_share_load":
        "each motor's peak torque at least 80 N.m (63 % of 127 N.m) and the four within 20 N.m of each other, and the "
        "peak speed at least 275 rpm (half of 550 rpm). Torque: Fig. 17's axis spans +-100 N.m with 20 N.m ticks, so "
        "the robot's torques peaked between 80 and 100 N.m, and 'similar maximum amplitude' means within one tick. "
        "Speed: the paper names 550 rpm as the limit approached and Fig. 19's axis runs to 600 rpm; half of it is our "
        "reading of 'approach' (the speed follows mostly from the trajectory: 287 rpm for an exact track on Table I's "
        "geometry, less when the z error shrinks the motion's 50 mm amplitude)",
    "pnp_below_half_peak":
        "every motor below 63.5 N.m (50 % of 127 N.m) in every pick-and-place run: the paper's own bound (Sec. V-D, "
        "Fig. 23, whose axis spans +-50 N.m)",
}

#: the paper's numbers used by the magnitude grades (Tables VI-IX, Sec. V-C)
_P = {"spiral": (1.3, 3.6), "noload": (2.1, 2.4, 1.4), "load": (2.14, 1.7, 1.33), "mtot_load": 0.825,
      "vertical_z_p2p": 3.88 + 3.31}


def magnitude(quantity, ours, paper):
    """{"quantity", "ours", "paper", "ratio", "within_2x"} (None when ours is not finite)."""
    if ours is None or not math.isfinite(ours) or not paper:
        return None
    r = float(ours) / float(paper)
    return {"quantity": quantity, "ours": float(ours), "paper": float(paper), "ratio": r,
            "within_2x": bool(0.5 <= r <= 2.0)}


def _worst(cases):
    """Top-level magnitude of a two-case claim: the case farthest from the paper, with both listed."""
    got = {k: m for k, m in cases.items() if m is not None}
    if len(got) < len(cases):
        return None
    k = max(got, key=lambda c: abs(math.log(got[c]["ratio"])) if got[c]["ratio"] > 0 else math.inf)
    out = dict(got[k])
    out["case"] = k
    out["within_2x"] = all(m["within_2x"] for m in got.values())
    out["cases"] = got
    return out


def _index(cells):
    return {(c["experiment"], c["controller"]): c for c in cells}


def evaluate_claims(cells, Mtot0, Itot0=None, internal_torque=None):
    """The claims on one plant's cells (list of cell dicts); ``Mtot0``: the plant's Mtot without payload
    (kg, None if unknown); ``internal_torque``: the Sec. II-C demonstration's numbers (or None)."""
    cx = _index(cells)
    C = []

    def metric(exp, cid, key=GRADED_METRIC):
        c = cx.get((exp, cid))
        if c is None or not c.get("completed"):
            return float("nan")
        return c["metrics"].get(key, float("nan"))

    def claim(cid, text, used, direction, measured, paper=None, mag=None, note="", direction_true=None, **extra):
        failed = [f"{e} / {k}" for e, k in used if not (cx.get((e, k)) or {}).get("completed", False)]
        ok = (not failed) and bool(direction)
        d = {"id": cid, "claim": text, "evaluated": not failed, "direction": ok if not failed else None,
             "reproduced": ok, "magnitude": None if failed else mag, "threshold": THRESHOLDS.get(cid),
             "graded_on": GRADED_METRIC, "measured": measured, "paper": paper,
             "note": note if not failed else f"not evaluated: incomplete run(s) {', '.join(failed)}"}
        if direction_true is not None and not failed:
            d["direction_true_position"] = bool(direction_true)
        d.update(extra)
        C.append(d)

    S, N, L = "spiral-20g", "pnp-30g-noload", "pnp-20g-load200g"
    r = lambda e, c: metric(e, c)                               # noqa: E731
    rt = lambda e, c: metric(e, c, "rmse_mm")                   # noqa: E731
    pid, ff = r(S, "cartesian_pid"), r(S, "dual_space_ff")
    claim("spiral_ff_beats_pid", "FF beats the Cartesian PID on the spiral (paper: RMSE 1.3 against 3.6 mm)",
          [(S, "cartesian_pid"), (S, "dual_space_ff")], ff < pid,
          {"ff_rmse_mm": ff, "pid_rmse_mm": pid, "ff_over_pid": ff / pid,
           "improvement_peak_to_peak": 1 - metric(S, "dual_space_ff", "peak_to_peak_xy_mm_measured")
           / metric(S, "cartesian_pid", "peak_to_peak_xy_mm_measured")},
          {"ff_over_pid": _P["spiral"][0] / _P["spiral"][1], "improvement_peak_to_peak": 0.60},
          magnitude("FF / PID RMSE", ff / pid, _P["spiral"][0] / _P["spiral"][1]),
          note="Table III's gains as printed (SI); see the report's 'what if: gains x4' row",
          direction_true=rt(S, "dual_space_ff") < rt(S, "cartesian_pid"))
    # the not-retuned FF against the tuned one, on the same trajectory (Table VII)
    for cid, text, exp, worse, better, paper in (
            ("noload_mistuned_ff_degrades", "No load, 30 G: FF with Kffc 0.825 (not retuned) is worse than with 0.625",
             N, "0.825", "0.625", _P["noload"][1] / _P["noload"][0]),
            ("load_mistuned_ff_degrades", "200 g, 20 G: FF with Kffc 0.625 (not retuned) is worse than with 0.825",
             L, "0.625", "0.825", _P["load"][0] / _P["load"][1])):
        w, b = f"dual_space_ff_Kffc_{worse}", f"dual_space_ff_Kffc_{better}"
        claim(cid, text, [(exp, b), (exp, w)], r(exp, w) > r(exp, b),
              {f"ratio_{worse}_over_{better}": r(exp, w) / r(exp, b)}, {"ratio": paper},
              magnitude(f"RMSE Kffc {worse} / {better}", r(exp, w) / r(exp, b), paper),
              direction_true=rt(exp, w) > rt(exp, b))
    # the adaptive controller against the not-retuned and the best-tuned FF, both load cases (Tables VIII-IX)
    AD = "dual_space_adaptive"
    mistuned = {N: "dual_space_ff_Kffc_0.825", L: "dual_space_ff_Kffc_0.625"}
    best = {N: "dual_space_ff_Kffc_0.625", L: "dual_space_ff_Kffc_0.825"}
    for cid, text, ff_of, tag, paper, note in (
            ("adaptive_keeps_performance", "Adaptive, one configuration for both cases, beats the FF that was not retuned",
             mistuned, "mistuned", {N: _P["noload"][2] / _P["noload"][1], L: _P["load"][2] / _P["load"][0]}, ""),
            ("adaptive_beats_best_ff", "The adaptive controller beats the best-tuned FF in both load cases",
             best, "best", {N: _P["noload"][2] / _P["noload"][0], L: _P["load"][2] / _P["load"][1]},
             "not expected on the simplified plant, where the best-tuned FF has an exact model")):
        cases = {"noload": N, "load": L}
        ours = {k: r(e, AD) / r(e, ff_of[e]) for k, e in cases.items()}
        claim(cid, text, [(e, AD) for e in cases.values()] + [(e, ff_of[e]) for e in cases.values()],
              all(v < 1 for v in ours.values()), {f"{k}_adaptive_over_{tag}": v for k, v in ours.items()},
              {k: paper[e] for k, e in cases.items()},
              _worst({k: magnitude(f"RMSE adaptive / {tag} FF", ours[k], paper[e]) for k, e in cases.items()}),
              note=note, direction_true=all(rt(e, AD) < rt(e, ff_of[e]) for e in cases.values()))
    _estimate_claims(claim, cx, Mtot0)
    _torque_claims(claim, cx, cells)
    P = "pnp-20g-schedule200g"
    s625, s825, sad = r(P, "dual_space_ff_Kffc_0.625"), r(P, "dual_space_ff_Kffc_0.825"), r(P, "dual_space_adaptive")
    claim("schedule_adaptive_wins", "Payload schedule (ours): the adaptive controller beats FF with either fixed Kffc",
          [(P, "dual_space_ff_Kffc_0.625"), (P, "dual_space_ff_Kffc_0.825"), (P, "dual_space_adaptive")],
          sad < min(s625, s825), {"adaptive_over_ff625": sad / s625, "adaptive_over_ff825": sad / s825})
    if internal_torque is not None:
        C.append(internal_torque)
    return C


def _estimate_claims(claim, cx, Mtot0):
    N, L = "pnp-30g-noload", "pnp-20g-load200g"
    starts = [list(t) for t, _ in THETA0]

    def est(exp, cid, key, j):
        c = cx.get((exp, cid))
        if c is None or not c.get("completed"):
            return float("nan")
        v = c["metrics"].get(key)
        return float(v[j]) if v else float("nan")

    used = [(e, cid) for cid in ADAPTIVE_IDS for e in (N, L)]
    if Mtot0 is not None:
        per, errs = {}, []
        for (th, cid) in THETA0:
            m1, m0 = est(L, cid, "theta_hat_end_of_first_move", 0), est(N, cid, "theta_hat_end_of_first_move", 0)
            e1 = abs(m1 - (Mtot0 + 0.2)) / (Mtot0 + 0.2)
            per[str(tuple(th))] = {"load_Mtot_hat": m1, "rel_err_load": e1, "noload_Mtot_hat": m0,
                                   "rel_err_noload": abs(m0 - Mtot0) / Mtot0}
            errs.append((e1, m1))
        worst = max(errs, key=lambda t: t[0] if math.isfinite(t[0]) else math.inf)
        claim("mtot_converges_first_move",
              "With load, Mtot_hat has converged (within 5 %) before the first stop point, from every initial estimate",
              used, all(e <= 0.05 for e, _ in errs), {"true_load_kg": Mtot0 + 0.2, "true_noload_kg": Mtot0,
                                                      "by_initial_estimate": per},
              {"load": _P["mtot_load"], "noload": 0.625},
              magnitude("Mtot_hat at the first stop, 200 g (worst start)", worst[1], _P["mtot_load"]),
              note="the plant's Mtot is M_plate + 2 M_forearm (+ payload), the lumped mass of eq. 1; the paper states "
                   "the convergence before the first stop for the 200 g case only (the no-load numbers are listed)",
              initial_estimates=starts)
    pairs = {cid: [(L, N)] for cid in ADAPTIVE_IDS}
    # from the paper's start, also at equal move times (0.1 s and 0.125 s), the comparison of Figs. 32-33
    pairs["dual_space_adaptive"] += [("pnp-20g-load200g", "pnp-20g-noload"), ("pnp-12.5g-load200g", "pnp-12.5g-noload")]
    used_i = sorted({(e, cid) for cid, ps in pairs.items() for p in ps for e in p})
    per, ok = {}, True
    for (th, cid) in THETA0:
        diffs = {f"{a} - {b}": est(a, cid, "theta_hat_settled", 1) - est(b, cid, "theta_hat_settled", 1)
                 for a, b in pairs[cid]}
        moved = est(N, cid, "theta_hat_settled", 1) - th[1]
        per[str(tuple(th))] = {"settled_Itot_hat_load_minus_noload": diffs, "settled_minus_start_noload": moved}
        ok = ok and all(abs(v) < 0.0012 for v in diffs.values())
    claim("itot_barely_reacts", "Itot_hat barely reacts to the payload, from every initial estimate", used_i, ok,
          {"by_initial_estimate": per},
          note="from Itot_hat(0) = 0.012, the simplified plant's own Itot, this holds by construction there; the "
               "other starts are the evidence (settled_minus_start shows that the estimate does move)",
          initial_estimates=starts)


def _torque_claims(claim, cx, cells):
    V = ("vertical-100g", "dual_space_ff")
    v = (cx.get(V) or {}).get("metrics", {})
    zp = (v.get("peak_to_peak_mm_measured") or {}).get("z", float("nan"))
    claim("vertical_100g_tracks", "At 100 G the FF keeps the robot stable with a z error of at most the robot's "
                                  "[-3.31, 3.88] mm",
          [V], zp <= _P["vertical_z_p2p"], {"z_peaks_mm": v.get("peaks_mm_measured", {}).get("z"),
                                           "z_peak_to_peak_mm": zp},
          {"z_peaks_mm": [-3.31, 3.88], "z_peak_to_peak_mm": _P["vertical_z_p2p"]},
          magnitude("z error peak-to-peak (mm)", zp, _P["vertical_z_p2p"]))
    tau = v.get("tau_peak_Nm") or [float("nan")] * 4
    spd = v.get("speed_peak_rpm") or [float("nan")] * 4
    claim("100g_motors_share_load", "At 100 G all four motors share the load and approach their torque-speed limits",
          [V], min(tau) >= 80.0 and max(tau) - min(tau) <= 20.0 and min(spd) >= 275.0,
          {"tau_peak_Nm": tau, "speed_peak_rpm": spd, "envelope_use": v.get("envelope_use"),
           "clipped_steps": v.get("clipped_steps")},
          {"tau_peak_Nm_between": [80.0, 100.0], "limits": {"tau_Nm": 127.0, "speed_rpm": 550.0}},
          note="envelope_use = max |tau| / torque available at the same speed on this plant's own envelope")
    pk_cells = [(c["experiment"], c["controller"]) for c in cells if c["experiment"].startswith("pnp")] or \
        [("pnp-30g-noload", "dual_space_ff_Kffc_0.625")]
    fr = [max(cx[k]["metrics"].get("tau_peak_fraction", [np.nan])) for k in pk_cells if (cx.get(k) or {}).get("completed")]
    pk = max(fr) if fr else float("nan")
    claim("pnp_below_half_peak", "In the pick-and-place runs no motor reaches 50 % of its peak torque",
          pk_cells, pk < 0.5, {"max_tau_peak_fraction": pk, "max_tau_peak_Nm": 127.0 * pk}, {"below_fraction": 0.5})
