"""Chapter-3 subsystem models, one file each: joystick (3.1), valve (3.3)-(3.7), (3.16)-(3.17),
spool (3.8)-(3.15), actuator (3.18)-(3.21), backhoe (3.23), and their interconnection
``slave`` (Fig. 3.1). Each exposes its dynamics, its storage function and its supply rate."""

from hydrojax.plant.models import actuator, backhoe, joystick, rigid_body, slave, spool, valve

__all__ = ["actuator", "backhoe", "joystick", "rigid_body", "slave", "spool", "valve"]
