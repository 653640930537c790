"""CAN backends of the real apparatus and the bus they share (``docs/devices-canopen.md``).

The package exports the bus (light: no python-can or canopen import); the
backends (``cia402``, ``jr3``, ``netft``) are chosen by name in a rig file
through :data:`hapticlab.devices.registry.BACKENDS` and imported then.
"""

from hapticlab.devices.can.bus import (
    BusLoad,
    BusOverloadError,
    CanBus,
    CanBusSection,
    check_load,
    check_rig_buses,
    rig_bus_loads,
)

__all__ = [
    "BusLoad",
    "BusOverloadError",
    "CanBus",
    "CanBusSection",
    "check_load",
    "check_rig_buses",
    "rig_bus_loads",
]
