"""Stability maps over the R4 workspace and over (Kp, Kd) (``r4 stability --map``).

The workspace grid is the paper's cylinder (radius 0.3 m, height 0.1 m about z = -0.55 m),
limited to the points that :func:`r4cosim.controllers.kinematics.check_pose` accepts. At each
point the plant FMU is linearized (one Model Exchange instance whose states are set to the
point; the CS route opens the FMU per point), the controller is linearized there and the
closed loop's spectral radius and the MIMO disk margin at the plant input are computed. The
worst point is the one with the smallest disk margin (the spectral radius is dominated by the
slow integral pole, about 1 - 7.5e-6 everywhere for the paper's PID). At that point the stable
region of (Kp, Kd) is mapped on a log grid, the other gains kept.
"""

import json
import math
import os
import time

import control
import numpy as np

from r4cosim.controllers.kinematics import check_pose
from r4cosim.host.errors import ConfigError

__all__ = ["stability_map", "workspace_grid"]

RADIUS_M = 0.3
HEIGHT_M = 0.1
Z_CENTER_M = -0.55


def workspace_grid(grid=(7, 7, 3), geo=None):
    """Reachable points (m) of the cylinder r <= 0.3 m, z in [-0.6, -0.5] m on an nx x ny x nz grid."""
    nx, ny, nz = grid
    xs = np.linspace(-RADIUS_M, RADIUS_M, nx) if nx > 1 else np.array([0.0])
    ys = np.linspace(-RADIUS_M, RADIUS_M, ny) if ny > 1 else np.array([0.0])
    zs = np.linspace(Z_CENTER_M - HEIGHT_M / 2, Z_CENTER_M + HEIGHT_M / 2, nz) if nz > 1 else np.array([Z_CENTER_M])
    pts, skipped = [], []
    for z in zs:
        for x in xs:
            for y in ys:
                if math.hypot(x, y) > RADIUS_M + 1e-12:
                    continue
                p = np.array([x, y, z])
                why = check_pose(p, geo)
                (skipped if why else pts).append((p, why))
    return [p for p, _ in pts], [(p.tolist(), why) for p, why in skipped], zs


def stability_map(controller="pid", plant="simplified", params=None, gains=None, delay=0, grid=(7, 7, 3),
                  out=None, method="auto", payload_kg=0.0, gain_grid=(31, 31), kp_range=(1e1, 1e8),
                  kd_range=(1e-2, 1e6)):
    """Spectral radius and disk margin over the workspace; stable (Kp, Kd) region at the worst point.

    Parameters
    ----------
    controller, plant, params, gains, delay, method, payload_kg
        As :func:`r4cosim.stability.analyze`.
    grid : (int, int, int)
        Workspace grid (x, y, z); points outside the cylinder or not reachable are skipped.
    out : str, optional
        Folder for ``stability_map.json``, ``stability_map.png`` and ``gain_region.png``.
    gain_grid : (int, int)
        Number of Kp and Kd values (log spaced over ``kp_range`` N/m and ``kd_range`` N s/m;
        joint gains in N.m/rad and N.m s/rad for joint-pid).

    Returns
    -------
    dict
        ``points`` (X, spectral_radius, disk_margin, stable), ``worst``, ``gain_region``,
        ``files``, ``elapsed_s``.
    """
    from r4cosim import stability as st
    from r4cosim.controllers import make_controller, GainError
    t0 = time.perf_counter()
    try:
        ctrl = make_controller(controller, **(gains or {}))
    except GainError as e:
        raise ConfigError(str(e)) from None
    geo = ctrl.geometry
    path = st._resolve(plant)
    if method == "auto":
        method = st._auto_method(path)
    pts, skipped, zs = workspace_grid(grid, geo)
    if not pts:
        raise ConfigError(f"no reachable point on the {grid} grid")
    rows = []
    me = st._MEPlant(path, params, payload_kg, pts[0]) if method == "me" else None
    try:
        for X in pts:
            if me is not None:
                sysc, info = st._me_system(me, X, geo)
                Pd = st.discretize(sysc)
            else:
                Pd, info = st.linearize_plant(path, X, params, "cs", payload_kg, return_info=True, geo=geo)
            lc = st.controller_model(controller, gains, X, q0=info["q0"], tau0=info["tau0"], geo=geo)
            iq = [list(Pd.output_labels).index(f"q[{i}]") for i in range(1, 5)]
            Acl = st.closed_loop_matrix(Pd.A, Pd.B, Pd.C[iq], lc, delay)
            rho = st.spectral_radius(Acl)
            zeta = st._damping(control.ss(Acl, np.zeros((Acl.shape[0], 1)), np.zeros((1, Acl.shape[0])), 0, st.H_S))
            dm = float("nan")
            if lc.kind != "zero" and rho < 1:
                _, Lu = st.loop_transfers(Pd, lc, delay)
                dm = float(st.disk_margin(Lu)["alpha"])
            rows.append({"X": [float(v) for v in X], "spectral_radius": rho, "stable": bool(rho < 1), "min_damping": zeta,
                         "disk_margin": dm, "_Pd": Pd, "_info": info})
    finally:
        if me is not None:
            me.close()
    finite = [r for r in rows if math.isfinite(r["disk_margin"])]
    worst = min(finite, key=lambda r: r["disk_margin"]) if finite else max(rows, key=lambda r: r["spectral_radius"])
    worst_rho = max(rows, key=lambda r: r["spectral_radius"])
    region = _gain_region(st, controller, gains, worst, delay, geo, gain_grid, kp_range, kd_range)
    res = {
        "controller": controller, "plant": path, "method": method, "delay_samples": delay,
        "grid": list(grid), "z_levels_m": [float(z) for z in zs],
        "workspace": f"cylinder r <= {RADIUS_M} m, z in [{Z_CENTER_M - HEIGHT_M / 2}, {Z_CENTER_M + HEIGHT_M / 2}] m, "
                     "reachable points only (check_pose)",
        "n_points": len(rows), "skipped": skipped,
        "points": [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows],
        "all_stable": all(r["stable"] for r in rows),
        "worst": {"by": "smallest disk margin", "X": worst["X"], "disk_margin": worst["disk_margin"],
                  "spectral_radius": worst["spectral_radius"]},
        "largest_spectral_radius": {"X": worst_rho["X"], "spectral_radius": worst_rho["spectral_radius"]},
        "gain_region": region,
        "notes": list(rows[0]["_info"].get("notes", [])),
    }
    res["files"] = []
    if out:
        os.makedirs(out, exist_ok=True)
        res["files"] = [os.path.join(out, "stability_map.json"), os.path.join(out, "stability_map.png"),
                        os.path.join(out, "gain_region.png")]
        _plot_workspace(res, zs, res["files"][1])
        _plot_gains(res, res["files"][2])
    res["elapsed_s"] = time.perf_counter() - t0
    if out:
        with open(res["files"][0], "w", encoding="utf-8") as f:
            json.dump(st._jsonable(res), f, indent=1)
    return res


def _gain_region(st, controller, gains, worst, delay, geo, n, kp_range, kd_range):
    Pd, info = worst["_Pd"], worst["_info"]
    iq = [list(Pd.output_labels).index(f"q[{i}]") for i in range(1, 5)]
    X = np.array(worst["X"])
    base = st.controller_model(controller, gains, X, q0=info["q0"], tau0=info["tau0"], geo=geo)
    if base.kind == "zero" or "Kp" not in base.gains or "Kd" not in base.gains:
        return {"skipped": f"controller '{controller}' has no Kp, Kd"}
    Kps = np.logspace(math.log10(kp_range[0]), math.log10(kp_range[1]), n[0])
    Kds = np.logspace(math.log10(kd_range[0]), math.log10(kd_range[1]), n[1])
    rho = np.empty((n[1], n[0]))
    g = dict(gains or {})
    for j, kd in enumerate(Kds):
        for i, kp in enumerate(Kps):
            g.update(Kp=float(kp), Kd=float(kd))
            lc = st.controller_model(controller, g, X, q0=info["q0"], tau0=info["tau0"], geo=geo)
            rho[j, i] = st.spectral_radius(st.closed_loop_matrix(Pd.A, Pd.B, Pd.C[iq], lc, delay))
    stable = rho < 1
    # Kd window at the paper's Kp, from the grid
    kp0, kd0 = base.gains["Kp"], base.gains["Kd"]
    return {"at": worst["X"], "Kp": Kps.tolist(), "Kd": Kds.tolist(), "spectral_radius": rho.tolist(),
            "stable": stable.tolist(), "paper_gains": {"Kp": kp0, "Kd": kd0},
            "Kd_stable_range_at_grid_Kp": {f"{kp:.4g}": ([float(Kds[stable[:, i]].min()), float(Kds[stable[:, i]].max())]
                                                          if stable[:, i].any() else None)
                                           for i, kp in enumerate(Kps)},
            "other_gains": {k: v for k, v in base.gains.items() if k not in ("Kp", "Kd")}}


def _plot_workspace(res, zs, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    pts = res["points"]
    nz = len(zs)
    fig, axs = plt.subplots(2, nz, figsize=(4.2 * nz, 7.6), squeeze=False, constrained_layout=True)
    rho = np.array([p["spectral_radius"] for p in pts])
    dm = np.array([p["disk_margin"] for p in pts])
    for k, z in enumerate(zs):
        sel = [i for i, p in enumerate(pts) if abs(p["X"][2] - z) < 1e-9]
        x = np.array([pts[i]["X"][0] for i in sel]); y = np.array([pts[i]["X"][1] for i in sel])
        # the slowest pole (the integral's) sits 7.5e-6 inside the unit circle everywhere: show the
        # distance in units of 1e-6 so that the colour bar reads without an offset
        for row, (vals, label, cmap) in enumerate((((1 - rho) * 1e6, "(1 - spectral radius) x 1e6", "viridis"),
                                                  (dm, "disk margin (plant input)", "plasma"))):
            ax = axs[row, k]
            v = vals[sel] if sel else np.array([])
            sc = ax.scatter(x, y, c=v, cmap=cmap, s=160, marker="s",
                            vmin=np.nanmin(vals) if np.isfinite(vals).any() else 0,
                            vmax=np.nanmax(vals) if np.isfinite(vals).any() else 1)
            ax.add_patch(plt.Circle((0, 0), RADIUS_M, fill=False, ls="--", color="gray"))
            ax.set_aspect("equal"); ax.set_xlim(-0.33, 0.33); ax.set_ylim(-0.33, 0.33)
            ax.set_title(f"{label}\nz = {z:.3f} m", fontsize=9)
            ax.set_xlabel("x (m)"); ax.set_ylabel("y (m)")
            cb = fig.colorbar(sc, ax=ax, shrink=0.8)
            cb.formatter.set_useOffset(False)
            cb.update_ticks()
    w = res["worst"]["X"]
    for ax in axs[1]:
        ax.plot(w[0], w[1], "rx", ms=12) if any(abs(w[2] - z) < 1e-9 for z in [zs[list(axs[1]).index(ax)]]) else None
    fig.suptitle(f"{res['controller']}: linearized closed loop over the workspace "
                 f"(worst disk margin {res['worst']['disk_margin']:.3f} at {np.round(w, 3).tolist()} m)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_gains(res, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    g = res["gain_region"]
    fig, ax = plt.subplots(figsize=(6.4, 5.2), constrained_layout=True)
    if "Kp" in g:
        Kp, Kd, rho = np.array(g["Kp"]), np.array(g["Kd"]), np.array(g["spectral_radius"])
        # at 0.1 ms every spectral radius is within 1e-3 of 1 (the slow poles), so a colour scale of
        # rho shows nothing: draw the two classes, and the boundary rho = 1
        from matplotlib.colors import ListedColormap
        pc = ax.pcolormesh(Kp, Kd, (rho < 1.0).astype(float), cmap=ListedColormap(["#d73027", "#1a9850"]),
                           vmin=0, vmax=1, shading="nearest")
        ax.contour(Kp, Kd, rho, levels=[1.0], colors="k", linewidths=1.5)
        ax.plot(g["paper_gains"]["Kp"], g["paper_gains"]["Kd"], "b*", ms=14, label="paper gains")
        ax.set_xscale("log"); ax.set_yscale("log")
        ax.set_xlabel("Kp"); ax.set_ylabel("Kd")
        cb = fig.colorbar(pc, ax=ax, ticks=[0.25, 0.75], label="closed loop (black line: spectral radius = 1)")
        cb.ax.set_yticklabels(["unstable", "stable"])
        ax.legend(loc="upper right")
        ax.set_title(f"{res['controller']}: stable (Kp, Kd) at the worst point {np.round(g['at'], 3).tolist()} m",
                     fontsize=9)
    else:
        ax.text(0.5, 0.5, g.get("skipped", "no gain map"), ha="center")
    fig.savefig(path, dpi=110)
    plt.close(fig)
