"""The project's one exception hierarchy.

Every error the package raises on purpose derives from :class:`WpmError`, so a caller (a
node, the CLI) can catch one type and turn it into a diagnostic or a JSON error.
"""

from __future__ import annotations


class WpmError(Exception):
    """Base class of every error raised by wheel_power_manager."""


class ConfigError(WpmError):
    """A configuration file is missing, malformed or non-physical.

    ``source`` names the file (or ``<dict>`` for in-memory configs) and ``key`` the dotted
    path of the offending entry, so the message points the user at the exact line to fix.
    """

    def __init__(self, source: str, key: str, message: str) -> None:
        self.source = source
        self.key = key
        self.reason = message
        super().__init__(f"{source}: {key}: {message}")


class InputError(WpmError):
    """A run-time input (sensor sample, demand, problem) is malformed or out of range."""


class SolverError(WpmError):
    """The QP solver failed in a way the caller must know about (never silently)."""


class CanError(WpmError):
    """A CAN frame could not be encoded, decoded or verified (CRC, counter, range)."""


class BagError(WpmError):
    """A rosbag could not be read or written."""
