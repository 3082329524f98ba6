"""Paper-style figures of recorded runs (matplotlib, written as PNG without a display)."""

import os

import numpy as np

__all__ = ["plot_errors", "plot_torques", "plot_torque_speed", "plot_acceleration", "plot_estimates",
           "plot_payload_schedule", "plot_internal_torque"]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path):
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def _zoom(r, zoom):
    if zoom is None:
        return slice(None)
    return (r.t >= zoom[0]) & (r.t <= zoom[1])


def plot_errors(runs, path, title, zoom=None):
    """Tracking error e = Xd - X per axis (mm) for several runs {label: RunResult}."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    for label, r in runs.items():
        sel = _zoom(r, zoom)
        e = 1e3 * r.error[sel]
        for j, ax in enumerate(axes):
            ax.plot(r.t[sel], e[:, j], lw=0.8, label=label)
    for j, ax in enumerate(axes):
        ax.set_ylabel(f"e_{'xyz'[j]} (mm)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("t (s)")
    return _save(fig, path)


def plot_torques(r, path, title, zoom=None, tau_peak=127.0):
    """Applied motor torques (N.m) of one run, with the peak torque as reference lines."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    sel = _zoom(r, zoom)
    for i in range(4):
        ax.plot(r.t[sel], r.tau_applied[sel, i], lw=0.8, label=f"motor {i + 1}")
    for s in (-1, 1):
        ax.axhline(s * tau_peak, color="k", ls="--", lw=0.8)
    ax.set_xlabel("t (s)"); ax.set_ylabel("torque (N.m)"); ax.set_title(title)
    ax.grid(alpha=0.3); ax.legend(fontsize=8, ncol=4)
    return _save(fig, path)


def plot_torque_speed(r, path, title, tau_peak=127.0, w_corner_rpm=275.0, w_max_rpm=550.0):
    """Fig. 19: applied torque against motor speed, with the torque-speed envelope."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 5))
    rpm = r.w * 60 / (2 * np.pi)
    step = max(1, r.steps // 20000)
    for i in range(4):
        ax.plot(rpm[::step, i], r.tau_applied[::step, i], ".", ms=1.5, label=f"motor {i + 1}")
    w = np.linspace(0, w_max_rpm, 200)
    env = np.where(w <= w_corner_rpm, tau_peak, tau_peak * (w_max_rpm - w) / (w_max_rpm - w_corner_rpm))
    for sw in (-1, 1):
        ax.plot(sw * w, sw * env, "k-", lw=1.2)
        ax.plot(sw * w, -sw * np.full_like(w, tau_peak), "k:", lw=0.8)
    ax.set_xlabel("motor speed (rpm)"); ax.set_ylabel("applied torque (N.m)")
    ax.set_title(title); ax.grid(alpha=0.3); ax.legend(fontsize=8, markerscale=6)
    return _save(fig, path)


def plot_acceleration(r, path, title, zoom=None, a_desired=None):
    """Fig. 20: plate z acceleration in G, from the second difference of the recorded position,
    beside the desired one (``a_desired``: (N,) m/s^2 on the run's samples)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    sel = np.ones(r.steps, bool) if zoom is None else (r.t >= zoom[0]) & (r.t <= zoom[1])
    h = r.t[1] - r.t[0]
    a_meas = np.gradient(np.gradient(r.X[:, 2], h), h) / 9.81
    ax.plot(r.t[sel], a_meas[sel], lw=0.8, label="plate z (second difference of x)")
    if a_desired is not None:
        ax.plot(r.t[sel], a_desired[:r.steps][sel] / 9.81, "--", lw=0.8, label="desired z")
    ax.set_xlabel("t (s)"); ax.set_ylabel("acceleration (G)"); ax.set_title(title)
    ax.grid(alpha=0.3); ax.legend(fontsize=8)
    return _save(fig, path)


def plot_estimates(runs, path, title, true_values=None):
    """Figs. 30-33: Mtot_hat and Itot_hat over time for several runs {label: RunResult}."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, r in runs.items():
        axes[0].plot(r.t, r.signals["Mtot_hat"], lw=1, label=label)
        axes[1].plot(r.t, r.signals["Itot_hat"], lw=1, label=label)
    for v in (true_values or {}).get("Mtot", []):
        axes[0].axhline(v, color="k", ls=":", lw=0.8)
    axes[0].set_ylabel("Mtot_hat (kg)"); axes[1].set_ylabel("Itot_hat (kg m^2)")
    axes[1].set_xlabel("t (s)"); axes[0].set_title(title)
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return _save(fig, path)


def plot_payload_schedule(runs, path, title):
    """The added pick-and-place case: error norm of each controller, payload and Mtot_hat."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for label, r in runs.items():
        axes[0].plot(r.t, 1e3 * np.linalg.norm(r.error, axis=1), lw=0.8, label=label)
        if "Mtot_hat" in r.signals:
            axes[2].plot(r.t, r.signals["Mtot_hat"], lw=1, label=f"{label}: Mtot_hat")
    any_r = next(iter(runs.values()))
    axes[1].plot(any_r.t, any_r.payload, "k", lw=1)
    mt = any_r.metadata.get("plant_Mtot_kg")
    if mt is not None:
        axes[2].plot(any_r.t, mt + any_r.payload, "k:", lw=1, label="true Mtot")
    axes[0].set_ylabel("|e| (mm)"); axes[1].set_ylabel("payload (kg)"); axes[2].set_ylabel("Mtot (kg)")
    axes[2].set_xlabel("t (s)"); axes[0].set_title(title)
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8); axes[2].legend(fontsize=8)
    return _save(fig, path)


def plot_internal_torque(series, path, title):
    """Fig. 4 of ours: internal torque (N.m) over time, {label: {"t": ..., "tau_internal": ...}}."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    for label, d in series.items():
        ax.plot(d["t"], d["tau_internal"], lw=1.2, label=label)
    ax.set_xlabel("t (s)"); ax.set_ylabel("internal torque (N.m)"); ax.set_title(title)
    ax.grid(alpha=0.3); ax.legend(fontsize=8)
    return _save(fig, path)
