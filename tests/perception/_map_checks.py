"""Checks of map cells shared by the tests of generated floors and tiny worlds."""

import numpy as np
from scipy import ndimage

from dashkb.perception.maps import FREE
from dashkb.perception.sensors import ROBOT_RADIUS_M

ROBOT_RADIUS = ROBOT_RADIUS_M


def room_mask(m, room):
    """Cells of map m whose centres lie inside the room's polygon."""
    x0, y0 = room.polygon.min(axis=0)
    x1, y1 = room.polygon.max(axis=0)
    mask = np.zeros(m.shape, dtype=bool)
    r0, c0 = (int(v) for v in np.ravel(m.cell_from_world(np.array([[x0, y0]]))))
    r1, c1 = (int(v) + 1 for v in np.ravel(m.cell_from_world(np.array([[x1, y1]]))))
    r0, c0 = max(r0, 0), max(c0, 0)
    rr, cc = np.mgrid[r0:r1, c0:c1]
    pts = m.world_from_cell(rr.ravel(), cc.ravel())
    mask[rr.ravel(), cc.ravel()] = room.contains(pts)
    return mask


def robot_fits(m, radius=ROBOT_RADIUS):
    return ndimage.distance_transform_edt(m.cells == FREE) > radius / m.resolution


def cell_of(m, xy):
    r, c = m.cell_from_world(np.asarray(xy, dtype=float).reshape(1, 2))
    return int(r[0]), int(c[0])
