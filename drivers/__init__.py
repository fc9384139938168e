"""Drivers produce frames: live sensors and recorded sessions.

`DriverError` is what a live driver raises when its sensor or the library it needs cannot be used (absent,
busy, no permission, a call that failed): an OSError, so that the command line reports it in one line
(exit 2) like any other unusable input, and the daemon's sensor thread reports it as `sensor_lost`."""


class DriverError(OSError):
    """A sensor, or the library that reads it, cannot be used; the message says which and what to do."""
