"""dashkb: a planner-facing spatial knowledge base for mobile robots.

It implements the Deep Spatial Affordance Hierarchy (DASH; Pronobis, Riccio, Rao) from 2-D laser
data: perceptual, peripersonal, topological and semantic layers tied together by a deep
generative spatial model, and adapters that turn the knowledge into planning problems.

Importing :mod:`dashkb` is light: it imports neither torch nor unified-planning.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
