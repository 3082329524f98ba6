"""Plain numpy versions of the kinematics and of the three laws, written straight from the
paper's equations (as restated in docs/interpretation.md), vectorized over the four legs, with no compilation.

They are what a user writes first (np.linalg.pinv every period), so they serve twice: as an
independent reference that the tests compare the compiled kinematics and laws with, sample by
sample, and as the "naive loop" baseline of the benchmark. The host runs these laws through
its Python controller path. Never used by a production path: the compiled kernels of
``kinematics.py`` are the product's kinematics.
"""

import numpy as np

from r4cosim.controllers import kinematics as kin
from r4cosim.controllers.kinematics import GEOMETRY_NOMINAL, WorkspaceError
from r4cosim.controllers.adaptive import DualSpaceAdaptive
from r4cosim.controllers.feedforward import DualSpaceFeedforward
from r4cosim.controllers.pid import CartesianPID

__all__ = ["CartesianPIDNumpy", "CartesianPIDPython", "DualSpaceFeedforwardNumpy", "DualSpaceAdaptiveNumpy",
           "NumpyKinematics", "LibraryKinematics"]

_EZ = np.array([0.0, 0.0, 1.0])


class NumpyKinematics:
    """Section 1's kinematics in numpy: rows are legs, u_i = (cos(i pi/2), sin(i pi/2), 0)."""

    def __init__(self, geometry=None):
        self.rb, self.rtp, self.l, self.L = GEOMETRY_NOMINAL if geometry is None else geometry
        a = np.arange(4) * np.pi / 2
        self.U = np.round(np.column_stack([np.cos(a), np.sin(a), np.zeros(4)]), 15)

    def ik(self, X):
        P = X + (self.rtp - self.rb) * self.U
        E, F = np.sum(P * self.U, axis=1), -P[:, 2]
        G = (np.sum(P * P, axis=1) + self.l ** 2 - self.L ** 2) / (2 * self.l)
        c = G / np.hypot(E, F)
        if np.any(np.abs(c) > 1):
            raise WorkspaceError(f"plate position {X} m is outside the workspace")
        return np.arctan2(F, E) - np.arccos(c)

    def _legs(self, X, q):
        c, s = np.cos(q)[:, None], np.sin(q)[:, None]
        A = self.rb * self.U + self.l * (c * self.U - s * _EZ)
        d = X + self.rtp * self.U - A
        r = self.l * (-s * self.U - c * _EZ)
        return d, r, c, s

    def jacobian(self, X, q=None):
        q = self.ik(X) if q is None else q
        d, r, _, _ = self._legs(X, q)
        return d / np.sum(d * r, axis=1)[:, None]

    def jdot_xdot(self, X, V):
        q = self.ik(X)
        d, r, c, s = self._legs(X, q)
        dr = np.sum(d * r, axis=1)
        qd = d @ V / dr
        dd = V - r * qd[:, None]
        ss = self.l * (-c * self.U + s * _EZ)
        return (np.sum(dd * dd, axis=1) - np.sum(d * ss, axis=1) * qd ** 2) / dr

    def fk(self, q, X):
        X = np.array(X, dtype=float)
        for _ in range(20):
            d, _, _, _ = self._legs(X, q)
            f = np.sum(d * d, axis=1) - self.L ** 2
            dx = np.linalg.lstsq(2 * d, f, rcond=None)[0]
            X -= dx
            if np.linalg.norm(dx) < 1e-12:
                return X
        raise WorkspaceError(f"forward kinematics did not converge for q = {q}")


class LibraryKinematics:
    """The same interface on the product's compiled kinematics (kinematics.py)."""

    def __init__(self, geometry=None):
        self.geo = GEOMETRY_NOMINAL if geometry is None else geometry

    def ik(self, X):
        return kin.inverse_kinematics(X, self.geo)

    def jacobian(self, X, q=None):
        return kin.jacobian(X, self.geo)

    def jdot_xdot(self, X, V):
        return kin.jacobian_dot_times(X, V, self.geo)

    def fk(self, q, X):
        return kin.forward_kinematics(q, X, self.geo, max_iter=kin.FK_ITER, tol=kin.FK_TOL)


class _Measured:
    """X = FK(q) warm-started, Jm and H = pinv(Jm) at the measured configuration."""

    def _measure(self, q):
        self._X = self.kin.fk(q, self._X)
        Jm = self.kin.jacobian(self._X, q)
        return Jm, np.linalg.pinv(Jm)

    def _qdd_d(self, ref):
        Xd, Vd, Ad = ref[0:3], ref[3:6], ref[6:9]
        return self.kin.jacobian(Xd) @ Ad + self.kin.jdot_xdot(Xd, Vd)

    def _derivative(self, e):
        d = np.zeros(3) if self._e_prev is None else (e - self._e_prev) / self.h
        self._e_prev = e
        return d

    kinematics = NumpyKinematics

    def _start(self):
        self.kin = self.kinematics(self.geometry)
        self._X = self.X0.copy()
        self._e_prev = None
        self._integ = np.zeros(3)
        self.params = self.state = None   # the Python path keeps its state in attributes


class CartesianPIDNumpy(_Measured, CartesianPID):
    """Eq. 3 in numpy."""

    name = "pid-numpy"
    compiled_step = None

    def reset(self, h=1e-4, geometry=None, X0=None):
        super().reset(h, geometry, X0)
        self._start()

    def _pid(self, q, ref):
        Jm, H = self._measure(q)
        ec = H @ (self.kin.ik(ref[0:3]) - q)
        self._integ += ec * self.h
        g = self.gains
        return Jm, H, ec, g["Kp"] * ec + g["Ki"] * self._integ + g["Kd"] * self._derivative(ec)

    def step(self, k, t, q, ref, tau, sig):
        _, H, ec, F = self._pid(q, ref)
        tau[:] = H.T @ F
        sig[:3] = ec
        return 0


class CartesianPIDPython(CartesianPIDNumpy):
    """Eq. 3 as a user's plain Python controller on the product's kinematics functions."""

    name = "pid-python"
    kinematics = LibraryKinematics


class DualSpaceFeedforwardNumpy(CartesianPIDNumpy, DualSpaceFeedforward):
    """Eq. 8 in numpy (the paper's form: feedforward at t_k)."""

    name = "ff-numpy"
    GAINS = DualSpaceFeedforward.GAINS

    def validate(self):
        super().validate()
        if self.gains["midstep"] != 0.0:
            from r4cosim.controllers.base import GainError
            raise GainError("controller 'ff-numpy' implements the paper's form only (midstep = 0); "
                            "use 'ff' for the mid-step option")

    def step(self, k, t, q, ref, tau, sig):
        _, H, ec, F = self._pid(q, ref)
        g = self.gains
        tau[:] = H.T @ (F + g["Kffc"] * ref[6:9]) + g["Kffa"] * self._qdd_d(ref)
        sig[:3] = ec
        return 0


class DualSpaceAdaptiveNumpy(_Measured, DualSpaceAdaptive):
    """Eqs. 11-14 in numpy."""

    name = "adaptive-numpy"
    compiled_step = None

    def reset(self, h=1e-4, geometry=None, X0=None):
        super().reset(h, geometry, X0)
        self._start()
        self._theta = np.array(self.gains["theta0"], dtype=float)
        self._clamps = 0

    def step(self, k, t, q, ref, tau, sig):
        g = self.gains
        Jm, H = self._measure(q)
        qdd_d = self._qdd_d(ref)
        ec = ref[0:3] - self._X
        ec_dot = self._derivative(ec)
        th = self._theta
        tau[:] = H.T @ (th[0] * ref[6:9] + g["Kp"] * ec + g["Kd"] * ec_dot) + th[1] * qdd_d
        s = ec_dot + g["lambda0"] / (1.0 + np.linalg.norm(ec)) * ec
        Y = np.column_stack([ref[6:9], Jm.T @ qdd_d])
        phi = Y.T @ s
        a = np.array([g["Mtot_bounds"][0], g["Itot_bounds"][0]])
        b = np.array([g["Mtot_bounds"][1], g["Itot_bounds"][1]])
        gam, delta = np.array(g["gamma"]), g["delta"]
        rate = gam * phi
        up = (th >= b) & (phi >= 0)
        down = (th <= a) & (phi <= 0)
        rate = np.where(up, gam * (1 + (b - th) / delta) * phi, rate)
        rate = np.where(down, gam * (1 + (th - a) / delta) * phi, rate)
        new = th + self.h * rate
        clipped = np.clip(new, a - delta, b + delta)
        self._clamps += int(np.count_nonzero(clipped != new))
        self._theta = clipped
        sig[:3] = (clipped[0], clipped[1], self._clamps)
        return 0
