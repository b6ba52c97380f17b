"""The project's error base: every error snce_nav raises for bad input (a file, a field, a message) or a graph
that does not answer derives from ``SnceNavError`` (through ``BagError``, ``SimError``, ``RosLayerError``), and
its message names what was wrong and where. The command line prints such errors as one line."""
from __future__ import annotations


class SnceNavError(Exception):
    """Base class of the errors of snce_nav's packages; the message names the file, field or node."""
