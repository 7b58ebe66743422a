"""Teleoperation controllers: kinematic (ch. 4), bond-graph locked systems (ch. 5) and their
generalisation to cascades of first-order passive blocks (ch. 6)."""

from hydrojax.controllers import bondgraph, cascade, kinematic

__all__ = ["bondgraph", "cascade", "kinematic"]
