"""One axis of a cell-by-cell ray traversal (Amanatides & Woo 1987), shared by the numba ray
kernels of :mod:`~dashkb.perception.occupancy`, :mod:`~dashkb.perception.visibility` and
:mod:`~dashkb.perception.raycast`.

Coordinates are in cell units along one axis: cell ``k`` spans ``[k, k+1)``. The module also
gives those kernels ``njit`` (numba's, or, without numba, a pass-through that keeps them
importable).
"""

from __future__ import annotations

import math

try:  # numba is a dependency; the fallback only keeps the module importable without it
    from numba import njit
except ImportError:  # pragma: no cover
    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f


@njit(cache=True, nogil=True)
def axis_step(pos: float, cell: int, d: float):
    """The traversal of one axis by a ray at ``pos`` (in cell ``cell``) with direction
    component ``d``: ``(step, t_delta, t_next)``, the cell step (+1, -1 or 0), the ray
    parameter per cell crossed, and the parameter from ``pos`` to the first cell boundary
    (``inf`` for both when ``d == 0``).

    Examples:
        >>> axis_step(2.25, 2, 0.5), axis_step(2.25, 2, -0.5)[0], axis_step(2.25, 2, 0.0)[0]
        ((1, 2.0, 1.5), -1, 0)
    """
    if d > 0.0:
        return 1, 1.0 / d, (cell + 1.0 - pos) / d
    if d < 0.0:
        return -1, -1.0 / d, (cell - pos) / d
    return 0, math.inf, math.inf
