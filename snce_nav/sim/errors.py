"""Errors raised by the simulator, each naming what was wrong and where."""
from __future__ import annotations

from snce_nav.errors import SnceNavError


class SimError(SnceNavError):
    """Base class of simulator errors."""


class ConfigError(SimError, ValueError):
    """An invalid simulator setting; the message names the field."""

    def __init__(self, field: str, value: object, why: str) -> None:
        self.field = field
        self.value = value
        super().__init__(f"invalid sim config field '{field}' = {value!r}: {why}")


class ConfigFileError(SimError):
    """A simulator configuration file that cannot be read or parsed, or holds invalid fields; names the file."""


class ScenarioError(SimError, ValueError):
    """A case whose humans cannot be placed (the crowd does not fit the scenario); names the count and size."""


class ActionError(SimError, ValueError):
    """An action that cannot be executed (wrong shape, NaN or inf); names the episodes."""
