"""Tracking and torque metrics of a run (R4_PAPER.md section 6, eqs. 45-46).

The error is e = Xd - X over the experiment window, with X the plate's true position (the
FMU's ``x`` output when it has one, else forward kinematics of the measured q).
"""

import numpy as np

__all__ = ["compute_metrics", "rmse_mm", "TAU_PEAK_NM"]

TAU_PEAK_NM = 127.0
RAD_S_TO_RPM = 60.0 / (2.0 * np.pi)


def rmse_mm(e):
    """Total RMSE (eq. 46) in mm of an (N, 3) error in m: sqrt of the sum of per-axis MS."""
    return float(1e3 * np.sqrt(np.sum(np.mean(e ** 2, axis=0))))


def _window(t, window):
    t0, t1 = window
    return (t >= t0 - 1e-12) & (t <= t1 + 1e-12)


def compute_metrics(t, Xd, X, tau_cmd, tau_applied, w, clipped, window, crest=None,
                    tau_peak_Nm=TAU_PEAK_NM):
    """Metrics over ``window`` (t0, t1) in s. Returns a JSON-ready dict (mm, N.m, rpm)."""
    sel = _window(t, window)
    if not sel.any():
        end = float(t[-1]) if t.size else 0.0
        return {"window_s": [float(window[0]), float(window[1])], "samples": 0,
                "note": f"no sample in the metric window [{window[0]:g}, {window[1]:g}] s: the run covers "
                        f"[{float(t[0]) if t.size else 0.0:g}, {end:g}] s (lengthen --t-end)"}
    e = Xd[sel] - X[sel]
    e_mm = 1e3 * e
    per_axis = 1e3 * np.sqrt(np.mean(e ** 2, axis=0))
    peaks = {ax: [float(e_mm[:, j].min()), float(e_mm[:, j].max())] for j, ax in enumerate("xyz")}
    exy = e_mm[:, :2]
    tau_peak = np.max(np.abs(tau_applied[sel]), axis=0)
    tau_cmd_peak = np.max(np.abs(tau_cmd[sel]), axis=0)
    m = {
        "window_s": [float(window[0]), float(window[1])],
        "samples": int(sel.sum()),
        "rmse_mm": rmse_mm(e),
        "rmse_axis_mm": {ax: float(per_axis[j]) for j, ax in enumerate("xyz")},
        "peaks_mm": peaks,
        "peaks_xy_mm": [float(exy.min()), float(exy.max())],
        "peak_to_peak_mm": {ax: peaks[ax][1] - peaks[ax][0] for ax in "xyz"},
        "peak_to_peak_xy_mm": float(exy.max() - exy.min()),
        "tau_peak_Nm": [float(v) for v in tau_peak],
        "tau_cmd_peak_Nm": [float(v) for v in tau_cmd_peak],
        "tau_peak_fraction": [float(v / tau_peak_Nm) for v in tau_peak],
        "tau_rms_Nm": [float(v) for v in np.sqrt(np.mean(tau_applied[sel] ** 2, axis=0))],
        "clipped_steps": int(np.count_nonzero(clipped[sel])),
    }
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
