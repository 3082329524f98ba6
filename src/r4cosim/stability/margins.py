"""Margins of a stable loop (they are not defined for an unstable one).

* per-axis gain and phase margins (``control.stability_margins``), loop-at-a-time: the loop is
  broken at one channel of the Cartesian force F (before tau = H^T F) while the other two axes
  stay closed; for ``joint-pid`` at one motor torque. Both upper and lower gain margins are
  reported (the PID loop on a double integrator is conditionally stable: reducing the gain
  destabilizes it too); ``gain_margin_db`` is the smallest |GM| in dB.
* MIMO disk margin at the plant input (the four torques, loop-at-a-time complex perturbations,
  balanced skew 0). ``control.disk_margins`` needs slycot (``ab13md``) for MIMO loops; when
  slycot is missing the same quantity is computed by its definition: alpha = 1 / max_w
  mu(S - I/2) with the mu upper bound inf_D sigma_max(D M D^-1) (D diagonal, minimized with
  scipy) on a frequency grid up to Nyquist. ``disk_method`` says which was used.
* delay margin in samples (:func:`r4cosim.stability.loop.delay_margin_samples`) and the
  estimate PM / (w_c h) from the phase margin and crossover frequency.
"""

import math
import warnings

import numpy as np
import control
import scipy.optimize

from r4cosim.stability.common import H_S

__all__ = ["disk_margin", "axis_margins", "HAVE_SLYCOT"]

_OMEGA_N = 600

try:  # control.disk_margins needs slycot's ab13md for MIMO loops
    import slycot  # noqa: F401
    HAVE_SLYCOT = True
except ImportError:
    HAVE_SLYCOT = False


def _omega(h=H_S, n=_OMEGA_N):
    return np.logspace(-1, math.log10(0.999 * math.pi / h), n)


def _mu_upper(M):
    """mu upper bound for scalar complex blocks: inf over diagonal D of sigma_max(D M D^-1)."""
    n = M.shape[0]
    s0 = np.linalg.norm(M, 2)
    if n == 1:
        return s0

    def f(ld):
        d = np.exp(np.r_[0.0, ld])
        return np.linalg.norm((d[:, None] * M) / d[None, :], 2)
    res = scipy.optimize.minimize(f, np.zeros(n - 1), method="Nelder-Mead",
                                  options={"xatol": 1e-5, "fatol": 1e-9 * max(s0, 1e-12), "maxiter": 2000})
    return min(s0, float(res.fun))


def disk_margin(L, omega=None, h=H_S):
    """Balanced (skew 0) disk margin of a square loop transfer L (u = -L u).

    Uses ``control.disk_margins`` when it can (SISO, or MIMO with slycot); else its definition:
    alpha = 1 / max_w mu(S - I/2), S = (I + L)^-1, with the D-scaled upper bound of mu
    (loop-at-a-time complex perturbations, as control.disk_margins' ab13md call).

    Returns
    -------
    dict
        ``alpha`` (disk margin), ``gain_margin_db``, ``phase_margin_deg`` (disk-based),
        ``omega_rad_s`` (worst frequency), ``method``.
    """
    omega = _omega(h) if omega is None else np.asarray(omega, float)
    if L.issiso() or HAVE_SLYCOT:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            DM, DGM, DPM = control.disk_margins(L, omega, skew=0.0, returnall=True)
        i = int(np.argmin(DM))
        return {"alpha": float(DM[i]), "gain_margin_db": float(np.min(DGM)), "phase_margin_deg": float(np.min(DPM)),
                "omega_rad_s": float(omega[i]),
                "method": "control.disk_margins" + (" (slycot ab13md)" if not L.issiso() else "")}
    n = L.ninputs
    Lj = np.asarray(L.frequency_response(omega).frdata).reshape(n, n, -1).transpose(2, 0, 1)
    I = np.eye(n)
    Ms = np.linalg.inv(I[None] + Lj) - 0.5 * I[None]
    sig = np.linalg.norm(Ms, 2, axis=(1, 2))
    order = np.argsort(sig)[::-1]
    best, i_best = 0.0, int(order[0])
    for i in order:                       # mu <= sigma_max: stop once no frequency can beat the best
        if sig[i] <= best:
            break
        mu = _mu_upper(Ms[i])
        if mu > best:
            best, i_best = mu, int(i)
    alpha = 1.0 / best if best > 0 else float("inf")
    gmin = (1 - 0.5 * alpha) / (1 + 0.5 * alpha)
    gmax = (1 + 0.5 * alpha) / (1 - 0.5 * alpha) if alpha < 2 else float("inf")
    gm_db = 20 * math.log10(min(1 / gmin, gmax)) if alpha < 2 else float("inf")
    if math.isinf(gmax):
        pm = 90.0
    else:
        c = (1 + gmin * gmax) / (gmin + gmax)
        pm = math.degrees(math.acos(c)) if abs(c) < 1 else float("inf")
    return {"alpha": alpha, "gain_margin_db": gm_db, "phase_margin_deg": pm, "omega_rad_s": float(omega[i_best]),
            "method": "definition: 1/max mu(S - I/2), D-scaled upper bound (slycot not installed)"}


def _db(g):
    return 20 * math.log10(g) if g and math.isfinite(g) and g > 0 else (float("inf") if g == float("inf") or
                                                                          (g is not None and not math.isfinite(g)) else None)


def axis_margins(LF, h=H_S, labels=None):
    """Loop-at-a-time classical margins per channel of L_F (other channels closed)."""
    m = LF.ninputs
    labels = labels or [f"ch{i + 1}" for i in range(m)]
    out = {}
    for i in range(m):
        mask = np.ones(m); mask[i] = 0.0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Lc = control.feedback(LF, np.diag(mask)) if m > 1 else LF
            Li = Lc[i, i]
            # frequency-response method: the polynomial one is ill-conditioned with the triple
            # pole at z = 1 (double integrator + integral) and poles near it
            Lfr = control.frd(Li, _omega(h, 1500), smooth=True)
            gm, pm, sm, wpc, wgc, wms = control.stability_margins(Lfr, returnall=True, method="frd")
        gm = np.atleast_1d(gm).astype(float); pm = np.atleast_1d(pm).astype(float)
        wpc = np.atleast_1d(wpc).astype(float); wgc = np.atleast_1d(wgc).astype(float)
        upper = [g for g in gm if g > 1]
        lower = [g for g in gm if g < 1]
        ipm = int(np.argmin(np.abs(pm))) if pm.size else None
        pm_min = float(pm[ipm]) if ipm is not None else float("inf")
        wc = float(wgc[ipm]) if ipm is not None else float("nan")
        dm = disk_margin(Li, h=h)
        out[labels[i]] = {
            "gain_margin_upper_db": _db(min(upper)) if upper else float("inf"),
            "gain_margin_lower_db": _db(max(lower)) if lower else None,
            "phase_margin_deg": pm_min,
            "crossover_rad_s": wc,
            "delay_margin_from_pm_samples": (math.radians(pm_min) / (wc * h)) if ipm is not None and wc > 0 else None,
            "stability_margin": float(np.min(np.atleast_1d(sm))) if np.size(sm) else None,
            "disk_margin": dm["alpha"],
        }
    return out



