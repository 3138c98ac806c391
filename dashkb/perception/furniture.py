"""Furniture of the generated office floors' rooms, placed in each room's local frame.

A room's frame (:class:`RoomFrame`, the generator's room records match it) has ``u`` along its
door wall from the room's start ``a`` and ``v`` from the door wall into the room; the pieces
(desks and chairs in offices, a big table and chairs in meeting rooms, counters and a table in
kitchens, sofas in living rooms) keep clear of the door's zone and of each other.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from dashkb.perception.raster import Rect, rects_overlap

__all__ = ["RoomFrame", "furnish"]


class RoomFrame(Protocol):
    """What :func:`furnish` reads of a room: its category code, its interior along the door
    wall (``a`` .. ``b``, width ``U``) and into the room (``depth``), its door interval along
    the wall, and the map rectangle of a local one."""

    code: str
    a: float
    depth: float
    door: tuple[float, float]

    @property
    def U(self) -> float: ...

    def world_rect(self, u0: float, v0: float, u1: float, v1: float) -> Rect: ...


class _Furnisher:
    """Collects furniture of one room in its local frame, refusing pieces that overlap the
    door's clearance zone or each other."""

    def __init__(self, sp: RoomFrame, rng: np.random.Generator):
        self.sp = sp
        self.rng = rng
        self.U = sp.U
        self.V = sp.depth
        d0, d1 = sp.door[0] - sp.a, sp.door[1] - sp.a
        self.door_mid = 0.5 * (d0 + d1)
        self.keep_clear: list[Rect] = [(d0 - 0.25, -1.0, d1 + 0.25, 1.3)]
        self.placed: list[Rect] = []
        self.items: list[tuple] = []

    @property
    def door_near_low(self) -> bool:
        """Whether the door is nearer the u = 0 end of the door wall."""
        return self.door_mid < 0.5 * self.U

    def box(self, u0: float, v0: float, u1: float, v1: float, *, gap: float = 0.02) -> bool:
        u0, u1 = max(0.0, u0), min(self.U, u1)
        v0, v1 = max(0.0, v0), min(self.V, v1)
        if u1 - u0 < 0.1 or v1 - v0 < 0.1:
            return False
        r = (u0, v0, u1, v1)
        if any(rects_overlap(r, k) for k in self.keep_clear) or any(rects_overlap(r, p, gap) for p in self.placed):
            return False
        self.placed.append(r)
        self.items.append(("rect", self.sp.world_rect(u0, v0, u1, v1)))
        return True

    def chair(self, u: float, v: float, radius: float | None = None) -> bool:
        r = float(self.rng.uniform(0.2, 0.25)) if radius is None else radius
        if u - r < 0.05 or u + r > self.U - 0.05 or v - r < 0.05 or v + r > self.V - 0.05:
            return False
        bb = (u - r, v - r, u + r, v + r)
        if any(rects_overlap(bb, k) for k in self.keep_clear) or any(rects_overlap(bb, p, 0.03) for p in self.placed):
            return False
        self.placed.append(bb)
        x, y = self.sp.world_xy(u, v)
        self.items.append(("disc", x, y, r))
        return True


def _furnish_office(f: _Furnisher, n_desks: int) -> None:
    rng, U, V = f.rng, f.U, f.V
    far_high = f.door_near_low  # the side wall away from the door is at u = U
    # desks along the back (window) wall, flush with the side wall away from the door
    dd = float(rng.uniform(0.7, 0.8))
    n_back = max(1, min(n_desks, int((U - 0.3) // 1.5)))
    dl = min(float(rng.uniform(1.4, 1.8)), (U - 0.15) / n_back)
    start = U - n_back * dl if far_high else 0.0
    for k in range(n_back):
        u0 = start + k * dl
        if f.box(u0, V - dd, u0 + dl - 0.02, V, gap=-0.01):
            f.chair(u0 + 0.5 * dl + float(rng.uniform(-0.15, 0.15)), V - dd - float(rng.uniform(0.32, 0.42)))
    left = n_desks - n_back
    # desks along the side wall away from the door, facing the wall
    side_u0, side_u1 = (U - dd, U) if far_high else (0.0, dd)
    v_top = V - dd - 0.75
    v = v_top
    while left > 0 and v - 1.5 > 1.4:
        if f.box(side_u0, v - 1.5, side_u1, v):
            cu = side_u0 - 0.38 if far_high else side_u1 + 0.38
            f.chair(cu, v - 0.75)
            left -= 1
        v -= 1.6
    # an island of two facing desks in the middle of a big room
    if left > 0 and U >= 4.6 and V >= 4.6:
        cu = 0.5 * U + float(rng.uniform(-0.2, 0.2))
        cv = 0.5 * (1.3 + V - dd - 0.8)
        if f.box(cu - 0.8, cv - 0.75, cu + 0.8, cv + 0.75):
            f.chair(cu, cv - 0.75 - 0.38)
            f.chair(cu, cv + 0.75 + 0.38)
    # cabinets / a bookshelf along the side wall next to the door, behind the door zone
    if rng.random() < 0.75:
        depth = float(rng.uniform(0.35, 0.45))
        length = float(rng.uniform(0.8, 2.0))
        v0 = float(rng.uniform(1.4, 1.8))
        if far_high:
            f.box(0.0, v0, depth, min(v0 + length, V - 0.1))
        else:
            f.box(U - depth, v0, U, min(v0 + length, V - 0.1))
    # a filing cabinet by the door, on the far side of it
    if rng.random() < 0.4:
        u0, u1 = (U - 0.5, U) if far_high else (0.0, 0.5)
        f.box(u0, 0.05, u1, 0.05 + float(rng.uniform(0.45, 0.6)))


def _furnish_meeting(f: _Furnisher) -> None:
    rng, U, V = f.rng, f.U, f.V
    margin = float(rng.uniform(1.05, 1.3))
    cu, cv = 0.5 * U, 0.5 * V + 0.15
    tu, tv = U - 2 * margin, V - 0.3 - 2 * margin
    width = float(rng.uniform(1.0, 1.4))
    along_u = tu >= tv
    if along_u:
        tv = min(tv, width)
    else:
        tu = min(tu, width)
    if tu < 0.8 or tv < 0.8:  # a small room: a round table
        rad = float(rng.uniform(0.45, 0.6))
        if f.chair(cu, cv, radius=rad):
            for k in range(4):
                a = 0.5 * math.pi * k
                f.chair(cu + (rad + 0.32) * math.cos(a), cv + (rad + 0.32) * math.sin(a))
        return
    if not f.box(cu - tu / 2, cv - tv / 2, cu + tu / 2, cv + tv / 2):
        return
    long_len = tu if along_u else tv
    n = max(1, int((long_len - 0.3) // 0.65))
    offs = (np.arange(n) - (n - 1) / 2) * (long_len - 0.3) / max(n, 1)
    for o in offs:
        for side in (-1, 1):
            if along_u:
                f.chair(cu + o, cv + side * (tv / 2 + 0.36))
            else:
                f.chair(cu + side * (tu / 2 + 0.36), cv + o)
    if rng.random() < 0.6:  # chairs at the table's ends
        for side in (-1, 1):
            if along_u:
                f.chair(cu + side * (tu / 2 + 0.36), cv)
            else:
                f.chair(cu, cv + side * (tv / 2 + 0.36))
    if rng.random() < 0.5:  # a sideboard against the back wall
        length = min(U - 0.6, float(rng.uniform(1.2, 2.0)))
        f.box(cu - length / 2, V - 0.45, cu + length / 2, V)


def _furnish_kitchen(f: _Furnisher) -> None:
    rng, U, V = f.rng, f.U, f.V
    depth = float(rng.uniform(0.6, 0.65))
    far_high = f.door_near_low
    # a fridge at the door-side end of the back wall, a counter along the rest of it, and
    # (often) a counter along the side wall away from the door
    if far_high:
        f.box(0.0, V - 0.7, 0.7, V, gap=-0.01)
        f.box(0.72, V - depth, U, V, gap=-0.01)
    else:
        f.box(U - 0.7, V - 0.7, U, V, gap=-0.01)
        f.box(0.0, V - depth, U - 0.72, V, gap=-0.01)
    side = rng.random() < 0.7
    if side:
        if far_high:
            f.box(U - depth, 1.4, U, V - depth, gap=-0.01)
        else:
            f.box(0.0, 1.4, depth, V - depth, gap=-0.01)
    # a table with chairs in the middle
    cu = 0.5 * U + (0.0 if not side else (-0.5 * depth if far_high else 0.5 * depth))
    cv = 0.5 * (1.4 + V - depth)
    if rng.random() < 0.5:
        rad = float(rng.uniform(0.4, 0.5))
        if f.chair(cu, cv, radius=rad):
            for k in rng.permutation(4)[: int(rng.integers(2, 5))]:
                a = 0.5 * math.pi * k
                f.chair(cu + (rad + 0.32) * math.cos(a), cv + (rad + 0.32) * math.sin(a))
    else:
        tl = float(rng.uniform(1.2, 1.6))
        tw = 0.8
        if f.box(cu - tl / 2, cv - tw / 2, cu + tl / 2, cv + tw / 2):
            for o in (-tl / 4, tl / 4):
                f.chair(cu + o, cv - tw / 2 - 0.33)
                f.chair(cu + o, cv + tw / 2 + 0.33)


def _furnish_living(f: _Furnisher) -> None:
    rng, U, V = f.rng, f.U, f.V
    sd = float(rng.uniform(0.85, 0.95))
    sl = min(U - 0.8, float(rng.uniform(1.8, 2.3)))
    cu = 0.5 * U + float(rng.uniform(-0.3, 0.3))
    if f.box(cu - sl / 2, V - sd, cu + sl / 2, V):
        ct = (cu - 0.55, V - sd - 0.45 - 0.6, cu + 0.55, V - sd - 0.45)
        if f.box(*ct):
            f.box(ct[0] - 0.45 - 0.8, ct[1] - 0.1, ct[0] - 0.45, ct[3] + 0.1)  # armchairs
            f.box(ct[2] + 0.45, ct[1] - 0.1, ct[2] + 0.45 + 0.8, ct[3] + 0.1)
    if rng.random() < 0.5:  # a second sofa along the side wall away from the door
        u0, u1 = (U - sd, U) if f.door_near_low else (0.0, sd)
        f.box(u0, 1.5, u1, min(1.5 + sl, V - sd - 0.1))
    if rng.random() < 0.7:  # a bookshelf on the door wall, away from the door
        length = float(rng.uniform(1.0, 1.8))
        if f.door_near_low:
            f.box(U - length, 0.0, U, 0.38)
        else:
            f.box(0.0, 0.0, length, 0.38)


def furnish(sp: RoomFrame, rng: np.random.Generator) -> list[tuple]:
    f = _Furnisher(sp, rng)
    if sp.code == "1PO":
        _furnish_office(f, 1)
    elif sp.code == "2PO":
        _furnish_office(f, 2)
    elif sp.code == "MPO":
        _furnish_office(f, int(rng.integers(3, 5)))
    elif sp.code == "LO":
        _furnish_office(f, int(rng.integers(4, 7)))
    elif sp.code == "MR":
        _furnish_meeting(f)
    elif sp.code == "KT":
        _furnish_kitchen(f)
    elif sp.code == "LR":
        _furnish_living(f)
    # EV: nothing
    return f.items
