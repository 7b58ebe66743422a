"""Teleoperation controllers: kinematic (ch. 4), bond-graph (ch. 5), cascade (ch. 6)."""
