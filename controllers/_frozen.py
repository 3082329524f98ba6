"""Results cached by the identity of read-only arrays (a built-in trajectory's, see
r4cosim.host.trajectories.build): a sweep, a reproduction or a benchmark runs the same trajectory
many times. Imports numpy only, so that the command line's argument checks load no numba."""

import weakref

import numpy as np

__all__ = ["FrozenArrayCache"]


class FrozenArrayCache:
    """Values computed from arrays nobody can change under us (read-only, owning their data), by
    the arrays' identity and a plain ``extra`` key; a weak reference to each array tells a live
    array from a new one that reuses a dead one's id. At most ``size`` entries, oldest dropped."""

    def __init__(self, size):
        self._size = size
        self._entries = {}

    @staticmethod
    def frozen(arrays):
        return all(isinstance(a, np.ndarray) and a.base is None and not a.flags.writeable for a in arrays)

    def get(self, arrays, extra):
        """The value stored for these arrays and ``extra``, else None (also for arrays not frozen)."""
        if not self.frozen(arrays):
            return None
        hit = self._entries.get((tuple(id(a) for a in arrays), extra))
        if hit is not None and all(ref() is a for ref, a in zip(hit[0], arrays)):
            return hit[1]
        return None

    def put(self, arrays, extra, value):
        """Store ``value`` for these arrays and ``extra``; nothing when they are not frozen."""
        if not self.frozen(arrays):
            return
        if len(self._entries) >= self._size:
            self._entries.pop(next(iter(self._entries)))
        self._entries[(tuple(id(a) for a in arrays), extra)] = (tuple(weakref.ref(a) for a in arrays), value)
