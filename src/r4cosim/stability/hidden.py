"""Poles of states that no input reaches or no output sees: they are not the loop's, so they
are set aside (listed, and left out of the verdict).

A pole z of (A, B, C) belongs to a minimal realization unless the Popov-Belevitch-Hautus test
fails there: rank [A - z I, B] < n (no input reaches the mode) or rank [A - z I; C] < n (no
output sees it). The ranks are taken with scipy's SVD on the system balanced by
``scipy.linalg.matrix_balance`` (the states mix m, m/s, N.m and m s), per cluster of equal poles:
their number that fails is the rank deficiency. The null vectors name the states involved. (The
test gives the poles a minimal realization keeps without forming it: control.minreal would, but
needs slycot, which is not a dependency; a test checks both agree where slycot is installed.)

Inputs: the reference and a torque at the plant input; outputs: plate position, arm angles and
commanded torques. A drive state of the high-fidelity plant with ``drive_on = 0`` is such a
state: its derivative is zero whatever happens, a pole at exactly z = 1 that the loop neither
moves nor sees.
"""

import numpy as np
import scipy.linalg

__all__ = ["hidden_modes", "without", "TOL"]

#: relative singular value below which a PBH matrix counts as rank deficient: hidden modes give
#: 1e-16 (ME: exact zeros of the model's structure) to 5e-10 (CS: finite-difference noise), the loop's own
#: modes 5e-6 and more (the slow integral pole of the paper's PID, barely reached by the reference)
TOL = 1e-7
#: poles closer than this are one cluster (one PBH test)
CLUSTER = 1e-8


def _balanced(A, B, C):
    _, (s, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    Ab = A * s[None, :] / s[:, None]
    Bb = B / s[:, None]
    Cb = C * s[None, :]
    Bb = Bb / np.maximum(np.linalg.norm(Bb, axis=0), 1e-300)[None, :]
    Cb = Cb / np.maximum(np.linalg.norm(Cb, axis=1), 1e-300)[:, None]
    return Ab, Bb, Cb, s


def _deficiency(M, scale):
    """(rank deficiency of M, its null space) with the relative tolerance TOL."""
    U, sv, Vh = np.linalg.svd(M)
    n_small = int(np.sum(sv < TOL * scale))
    return n_small, U[:, M.shape[0] - n_small:] if n_small else None, Vh[Vh.shape[0] - n_small:] if n_small else None


def hidden_modes(A, B, C, state_names=None):
    """Split the poles of (A, B, C) into those a minimal realization keeps and those set aside.

    Returns
    -------
    kept : ndarray of complex
    set_aside : list of dict
        ``pole`` (complex), ``unreached`` (no input reaches it), ``unseen`` (no output sees it),
        ``states`` (names of the states the mode lives on, largest share first).
    """
    A, B, C = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C))
    n = A.shape[0]
    if n == 0:
        return np.array([], complex), []
    names = list(state_names) if state_names is not None else [f"s{i}" for i in range(n)]
    poles = np.linalg.eigvals(A)
    Ab, Bb, Cb, s = _balanced(A, B, C)
    scale = max(1.0, np.linalg.norm(Ab, 2))
    order = np.argsort(-np.abs(poles))
    done = np.zeros(n, bool)
    kept, aside = [], []
    for i in order:
        if done[i]:
            continue
        z = poles[i]
        cl = [j for j in order if not done[j] and abs(poles[j] - z) <= CLUSTER * max(1.0, abs(z))]
        done[cl] = True
        zI = z * np.eye(n)
        nu, left, _ = _deficiency(np.hstack([Ab - zI, Bb]), scale)     # left null: w^H [A - zI, B] = 0
        no, _, right = _deficiency(np.vstack([Ab - zI, Cb]), scale)     # right null: [A - zI; C] v = 0
        n_hidden = min(len(cl), max(nu, no))
        for k, j in enumerate(cl):
            if k < len(cl) - n_hidden:
                kept.append(poles[j])
                continue
            w = np.zeros(n)
            if nu:
                w += np.sum(np.abs(left) ** 2, axis=1) / s ** 2     # back to the unbalanced states
            if no:
                w += np.sum(np.abs(right.T) ** 2, axis=1) * s ** 2
            share = w / w.sum()
            aside.append({"pole": complex(poles[j]), "unreached": bool(nu), "unseen": bool(no),
                          "states": [names[m].removeprefix("plant_") for m in np.argsort(-share) if share[m] > 0.05]})
    return np.array(kept, complex), aside


def without(poles, set_aside):
    """``poles`` less one occurrence of each set-aside pole (matched within 1e-7): the loop's
    poles when the set-aside ones are known from another evaluation of the same states."""
    p = list(np.asarray(poles, complex))
    for a in set_aside:
        z = a["pole"] if isinstance(a, dict) else a
        if not p:
            break
        d = [abs(v - z) for v in p]
        j = int(np.argmin(d))
        if d[j] <= 1e-7 * max(1.0, abs(z)):
            p.pop(j)
    return np.array(p, complex)
