"""The participant's screen and sound (``docs/devices-display.md``).

Backends of the device kind ``display``: ``none`` (shows nothing) and
``window`` (pygame-ce in a process of its own). Nothing here imports the
graphics library; the display process does.
"""
