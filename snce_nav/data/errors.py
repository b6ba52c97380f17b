"""Exceptions raised by snce_nav.data; each message says what was wrong and where (file, topic, field)."""
from __future__ import annotations

from snce_nav.errors import SnceNavError


class BagError(SnceNavError):
    """Base class of every error raised by snce_nav.data."""


class MessageDefinitionError(BagError):
    """The snce_nav_msgs .msg/.srv text could not be found or parsed."""


class BagWriteError(BagError):
    """A bag could not be written, or an episode was refused because it holds bad values."""


class BagReadError(BagError):
    """A bag is unreadable, truncated, damaged (a CRC or record check failed: file and byte offset), or not a
    snce_nav crowd bag."""


class BagPartialWarning(UserWarning):
    """``read_bag(..., allow_partial=True)`` left out the damaged or missing end of a bag (the text says what)."""
