"""Exceptions of the Zenoh layer; each message names the key expression, endpoint or file that was wrong."""
from __future__ import annotations

from snce_nav.errors import SnceNavError


class ZenohLayerError(SnceNavError):
    """Base class of every error raised by snce_nav.zenoh."""


class MalformedPayloadError(ZenohLayerError):
    """Bytes from the network (an attachment, a liveliness key, a payload) that do not decode."""


class SessionError(ZenohLayerError):
    """A Zenoh session that cannot be configured or opened (bad endpoint, refused credentials, no answer)."""


class TypeHashError(ZenohLayerError):
    """A ROS interface whose RIHS01 type hash is neither installed nor in the shipped table."""


class InvalidNameError(ZenohLayerError, ValueError):
    """A topic, service or interface type name that the dialects cannot map (e.g. ``a//b``, ``pkg/Type``)."""
