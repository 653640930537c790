"""CAN backends of the real apparatus and the bus they share (``docs/can-devices.md``)."""
