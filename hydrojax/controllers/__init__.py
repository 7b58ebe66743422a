"""Teleoperation controllers: kinematic (ch. 4) and bond-graph locked systems (ch. 5)."""

from hydrojax.controllers import bondgraph, kinematic

__all__ = ["bondgraph", "kinematic"]
