"""Action costs from probabilities and distances: the numbers the planning domains use.

Planners minimise a sum of integer action costs. A bet that holds with probability ``p`` costs
its surprisal, ``-ln p`` nats, so a plan of independent bets costs ``-ln`` of the probability
that all of them hold: minimising the cost maximises that probability. Costs are integers,
``round(SCALE * -ln p)``, with

* ``SCALE = 100`` cost units per nat: one unit is 0.01 nat, so probabilities one percent apart
  get different costs (``-ln 0.99 = 0.01``), and a path of probability 0.5 costs 69;
* a floor of 1: no action is free (a planner would otherwise be indifferent to detours
  through certain paths, p = 1);
* travel: a path also costs ``METRE_COST = 25`` units per metre of its length (0.25 nat per
  metre: a path of probability ``1/e`` weighs as much as 4 m of travel), so that plans prefer
  short routes among equally certain ones; a lattice step of 0.8 m costs 20.

``path_cost(p, length) = max(1, round(SCALE * -ln p + METRE_COST * length))``;
``probability_cost(p) = max(1, round(SCALE * -ln p))``; a person's answer at a novel place costs
``ASK_COST`` (the bother of asking, 3 nats, 12 m of travel) plus the probability cost of the
answer. Probabilities below ``min_probability`` (default 0.05, cost 300) give no fact at all:
such bets would cost more than most plans and only grow the problem. A known place or room
counts as one of a category only when the semantic layer gives it at least
``min_known_probability`` (default 0.25): its belief rests on what the robot saw there, and a
category it gives little weight to is not a known place of that category (a plan "recognising"
a corridor as an office at P = 0.05 would beat walking 12 m to a real office). Under the
loop's ``policy="bets"`` the bets on the goal's category at placeholders
(:mod:`~dashkb.planning.bets`) are stated down to
``min_bet_probability`` (default 1e-6, cost 1,382, 55 m of travel): one or two facts per
placeholder, so that the planner ranks every placeholder (the nearest-frontier behaviour is the
limit where all bets are equally unlikely) and has a plan while one is reachable.

Examples:
    >>> probability_cost(0.5), probability_cost(1.0), path_cost(1.0, 0.8), path_cost(0.5, 0.8)
    (69, 1, 20, 89)
    >>> CostModel(scale=10).probability(0.5)
    7
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError

__all__ = ["SCALE", "METRE_COST", "ASK_COST", "CostModel", "probability_cost", "path_cost",
           "probability_costs", "path_costs"]

#: Cost units per nat of surprisal.
SCALE = 100.0
#: Cost units per metre of travel along a path.
METRE_COST = 25.0
#: Cost units of asking a person (before the answer's own probability cost).
ASK_COST = 300


def _check_p(p: float, what: str = "probability") -> float:
    p = float(p)
    if not (0.0 < p <= 1.0):
        raise InvalidInputError(f"{what} must be in (0, 1] to have a cost, got {p!r}")
    return p


@dataclass(frozen=True)
class CostModel:
    """The scale of the integer action costs (see the module docstring).

    Attributes:
        scale: cost units per nat (``SCALE``).
        metre_cost: cost units per metre of path length (``METRE_COST``).
        ask_cost: cost units of asking a person (``ASK_COST``).
        min_probability: probabilities below this give no planning fact (in (0, 1)).
        min_known_probability: a known place or room is of a category for the planner when
            its probability reaches this (>= min_probability).
        min_bet_probability: the goal category's bets at placeholders give a fact when their
            probability reaches this (in (0, min_probability]).
    """

    scale: float = SCALE
    metre_cost: float = METRE_COST
    ask_cost: int = ASK_COST
    min_probability: float = 0.05
    min_known_probability: float = 0.25
    min_bet_probability: float = 1e-6

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise InvalidInputError(f"CostModel.scale must be > 0, got {self.scale!r}")
        if not (math.isfinite(self.metre_cost) and self.metre_cost >= 0):
            raise InvalidInputError(f"CostModel.metre_cost must be >= 0, got {self.metre_cost!r}")
        if int(self.ask_cost) != self.ask_cost or self.ask_cost < 0:
            raise InvalidInputError(f"CostModel.ask_cost must be a non-negative integer, got {self.ask_cost!r}")
        if not (0.0 < self.min_probability < 1.0):
            raise InvalidInputError(f"CostModel.min_probability must be in (0, 1), got {self.min_probability!r}")
        if not (self.min_probability <= self.min_known_probability < 1.0):
            raise InvalidInputError(f"CostModel.min_known_probability must be in [min_probability, 1), got "
                                    f"{self.min_known_probability!r}")
        if not (0.0 < self.min_bet_probability <= self.min_probability):
            raise InvalidInputError(f"CostModel.min_bet_probability must be in (0, min_probability], got "
                                    f"{self.min_bet_probability!r}")

    def probability(self, p: float) -> int:
        """``max(1, round(scale * -ln p))`` for p in (0, 1]."""
        return max(1, int(round(self.scale * -math.log(_check_p(p)))))

    def path(self, p: float, length_m: float) -> int:
        """``max(1, round(scale * -ln p + metre_cost * length_m))`` [length in m]."""
        length = float(length_m)
        if not (math.isfinite(length) and length >= 0):
            raise InvalidInputError(f"path length must be finite and >= 0 [m], got {length_m!r}")
        return max(1, int(round(self.scale * -math.log(_check_p(p, "path probability"))
                                + self.metre_cost * length)))

    def probabilities(self, p) -> np.ndarray:
        """Vectorised :meth:`probability`: int64 array of the shape of ``p``."""
        a = np.asarray(p, dtype=float)
        if a.size and not ((a > 0) & (a <= 1)).all():
            raise InvalidInputError(f"probabilities must be in (0, 1]; got values in "
                                    f"[{float(a.min())!r}, {float(a.max())!r}]")
        return np.maximum(1, np.rint(self.scale * -np.log(a))).astype(np.int64)

    def paths(self, p, length_m) -> np.ndarray:
        """Vectorised :meth:`path` over arrays of probabilities and lengths [m]."""
        a = np.asarray(p, dtype=float)
        length = np.asarray(length_m, dtype=float)
        if a.shape != length.shape:
            raise InvalidInputError(f"probabilities {a.shape} and lengths {length.shape} must have one shape")
        if a.size and not ((a > 0) & (a <= 1)).all():
            raise InvalidInputError("path probabilities must be in (0, 1]")
        if length.size and not (np.isfinite(length) & (length >= 0)).all():
            raise InvalidInputError("path lengths must be finite and >= 0 [m]")
        return np.maximum(1, np.rint(self.scale * -np.log(a) + self.metre_cost * length)).astype(np.int64)

    def travel(self, distance_m) -> np.ndarray | int:
        """``round(metre_cost * distance)``: the travel estimate for a straight-line distance [m]."""
        d = np.asarray(distance_m, dtype=float)
        out = np.rint(self.metre_cost * d).astype(np.int64)
        return int(out) if out.ndim == 0 else out


_DEFAULT = CostModel()


def probability_cost(p: float, model: CostModel = _DEFAULT) -> int:
    """The cost of a bet of probability ``p`` (see :meth:`CostModel.probability`)."""
    return model.probability(p)


def path_cost(p: float, length_m: float, model: CostModel = _DEFAULT) -> int:
    """The cost of a path of navigability ``p`` and length [m] (see :meth:`CostModel.path`)."""
    return model.path(p, length_m)


def probability_costs(p, model: CostModel = _DEFAULT) -> np.ndarray:
    """Vectorised :func:`probability_cost`."""
    return model.probabilities(p)


def path_costs(p, length_m, model: CostModel = _DEFAULT) -> np.ndarray:
    """Vectorised :func:`path_cost`."""
    return model.paths(p, length_m)
