"""Tracking and torque metrics of a run (the paper's eqs. 45-46).

The error is e = Xd - X over the experiment window, with X the plate's true position (the
FMU's ``x`` output when it has one, else forward kinematics of the measured q). Given the
measured arm angles q and the controller's (nominal) geometry, the same metrics are also
computed on the position the robot itself reports: forward kinematics of its encoders, as the
paper's errors were (Sec. V-A). Those carry the suffix ``_measured``.
"""

import numpy as np
from numba import njit

from r4cosim.controllers.kinematics import fk_into

__all__ = ["compute_metrics", "rmse_mm", "measured_positions", "TAU_PEAK_NM"]

TAU_PEAK_NM = 127.0
RAD_S_TO_RPM = 60.0 / (2.0 * np.pi)


def rmse_mm(e):
    """Total RMSE (eq. 46) in mm of an (N, 3) error in m: sqrt of the sum of per-axis MS."""
    return float(1e3 * np.sqrt(np.sum(np.mean(e ** 2, axis=0))))


@njit(cache=True, nogil=True)
def _fk_rows(q, geo, X_guess, out):
    for k in range(q.shape[0]):
        if fk_into(q[k], geo, X_guess[k], out[k], 20, 1e-12) < 0:
            out[k, :] = np.nan


def measured_positions(q, geo, X_guess):
    """Plate positions (N, 3) in m from the encoders' q (N, 4) through the four-leg forward
    kinematics in geometry ``geo``, each row started from ``X_guess`` (N, 3) (NaN where it fails)."""
    q = np.ascontiguousarray(q, dtype=np.float64)
    out = np.empty((q.shape[0], 3))
    _fk_rows(q, np.asarray(geo, dtype=np.float64), np.ascontiguousarray(X_guess, dtype=np.float64), out)
    return out


def _error_metrics(e, suffix=""):
    """RMSE (eq. 46), per-axis RMS and peaks of an (N, 3) error in m, keys ending in ``suffix``."""
    ms = np.mean(e ** 2, axis=0)                 # one pass per reduction over the (N, 3) rows
    lo, hi = 1e3 * e.min(axis=0), 1e3 * e.max(axis=0)
    peaks = {ax: [float(lo[j]), float(hi[j])] for j, ax in enumerate("xyz")}
    return {f"rmse_mm{suffix}": float(1e3 * np.sqrt(np.sum(ms))),
            f"rmse_axis_mm{suffix}": {ax: float(1e3 * np.sqrt(ms[j])) for j, ax in enumerate("xyz")},
            f"peaks_mm{suffix}": peaks,
            f"peaks_xy_mm{suffix}": [float(lo[:2].min()), float(hi[:2].max())],
            f"peak_to_peak_mm{suffix}": {ax: peaks[ax][1] - peaks[ax][0] for ax in "xyz"},
            f"peak_to_peak_xy_mm{suffix}": float(hi[:2].max() - lo[:2].min())}


def _window(t, window):
    t0, t1 = window
    return (t >= t0 - 1e-12) & (t <= t1 + 1e-12)


def compute_metrics(t, Xd, X, tau_cmd, tau_applied, w, clipped, window, crest=None,
                    tau_peak_Nm=TAU_PEAK_NM, q=None, geo=None):
    """Metrics over ``window`` (t0, t1) in s. Returns a JSON-ready dict (mm, N.m, rpm).

    With ``q`` (the recorded encoder angles) and ``geo`` (the controller's geometry) the error
    metrics are also given on the measured position (keys ``*_measured``), beside
    ``measured_minus_true_rms_mm``, the RMS distance between measured and true positions."""
    sel = _window(t, window)
    if not sel.any():
        end = float(t[-1]) if t.size else 0.0
        return {"window_s": [float(window[0]), float(window[1])], "samples": 0,
                "note": f"no sample in the metric window [{window[0]:g}, {window[1]:g}] s: the run covers "
                        f"[{float(t[0]) if t.size else 0.0:g}, {end:g}] s (lengthen --t-end)"}
    e = Xd[sel] - X[sel]
    tau_peak = np.max(np.abs(tau_applied[sel]), axis=0)
    tau_cmd_peak = np.max(np.abs(tau_cmd[sel]), axis=0)
    m = {
        "window_s": [float(window[0]), float(window[1])],
        "samples": int(sel.sum()),
        **_error_metrics(e),
        "tau_peak_Nm": [float(v) for v in tau_peak],
        "tau_cmd_peak_Nm": [float(v) for v in tau_cmd_peak],
        "tau_peak_fraction": [float(v / tau_peak_Nm) for v in tau_peak],
        "tau_rms_Nm": [float(v) for v in np.sqrt(np.mean(tau_applied[sel] ** 2, axis=0))],
        "clipped_steps": int(np.count_nonzero(clipped[sel])),
    }
    if q is not None and geo is not None:
        Xm = measured_positions(q[sel], geo, X[sel])
        m.update(_error_metrics(Xd[sel] - Xm, "_measured"))
        m["measured_minus_true_rms_mm"] = float(1e3 * np.sqrt(np.mean(np.sum((Xm - X[sel]) ** 2, axis=1))))
    if np.all(np.isfinite(w[sel])):
        m["speed_peak_rpm"] = [float(v) for v in np.max(np.abs(w[sel]), axis=0) * RAD_S_TO_RPM]
    if crest is not None:
        cs = _window(t, crest)
        if cs.any():
            ec = Xd[cs] - X[cs]
            m["crest_window_s"] = list(crest)
            m["crest_rmse_mm"] = rmse_mm(ec)
            m["crest_peaks_xy_mm"] = [float(1e3 * ec[:, :2].min()), float(1e3 * ec[:, :2].max())]
    return m
