"""The drivers' exception hierarchy (after python-can's ``can.exceptions``).

::

    DriverError
     ├── DriverInitializationError   a device or bus could not be opened/configured
     ├── DriverOperationError        an operation on an open device failed
     │    └── DecodeError            bytes from the wire that are not a valid message
     └── DriverTimeoutError          no answer in time
"""

from __future__ import annotations


class DriverError(Exception):
    """Base class of every driver error."""


class DriverInitializationError(DriverError):
    """A device, socket or bus could not be opened or configured."""


class DriverOperationError(DriverError):
    """An operation on an open device failed."""


class DecodeError(DriverOperationError):
    """A datagram or frame that is not a valid message (malformed, short, foreign)."""


class DriverTimeoutError(DriverError):
    """A device did not answer in time."""
