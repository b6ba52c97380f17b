"""Demonstration and offline-RL data as rosbag2 bags (MCAP storage, CDR, schemas embedded)."""
from snce_nav.data.errors import BagError, BagPartialWarning, BagReadError, BagWriteError, MessageDefinitionError
from snce_nav.data.reader import read_bag, read_metadata
from snce_nav.data.writer import BagWriter, validate_record, write_episodes

__all__ = [
    "BagError",
    "BagPartialWarning",
    "BagReadError",
    "BagWriteError",
    "BagWriter",
    "MessageDefinitionError",
    "read_bag",
    "read_metadata",
    "validate_record",
    "write_episodes",
]
