"""Exceptions of the ROS layer; each message says what was wrong and where (topic, field, node)."""
from __future__ import annotations

from snce_nav.errors import SnceNavError


class RosLayerError(SnceNavError):
    """Base class of every error raised by snce_nav.ros."""


class MalformedMessageError(RosLayerError):
    """A serialized message that does not decode, or decodes to values a node cannot use."""


class EpisodeAssemblyError(RosLayerError):
    """Messages of one episode that do not form a complete, consistent episode."""


class GraphError(RosLayerError):
    """The ROS graph (nodes, services) did not come up or stopped answering."""


class ParameterError(RosLayerError, ValueError):
    """A node parameter with a wrong type, an out-of-range value or an unknown name; the message names it
    and where it was set."""
