"""The error a user can fix by changing what they asked for: a bad task, setting or file, as one line."""

from __future__ import annotations


class ConfigError(ValueError):
    """A bad task name or parameter; the message is one line meant for the user."""
