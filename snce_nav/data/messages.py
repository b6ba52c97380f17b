"""The snce_nav_msgs interfaces, registered with rosbags from their .msg/.srv text (the single source).

The text is looked up first inside the package (`snce_nav/data/msg`, `snce_nav/data/srv`, where a wheel
ships it) and then in the source tree (`<repo>/msg_defs/msg`, `<repo>/msg_defs/srv`).
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from snce_nav.data.errors import MessageDefinitionError

PACKAGE = "snce_nav_msgs"
# Kilted matches the rclpy wheels the project deploys with; the std/geometry types are the same in Humble.
BASE_STORE = Stores.ROS2_KILTED

AGENT_STATE = f"{PACKAGE}/msg/AgentState"
CROWD_STATE = f"{PACKAGE}/msg/CrowdState"
EPISODE_STATUS = f"{PACKAGE}/msg/EpisodeStatus"
RESET_EPISODE_REQUEST = f"{PACKAGE}/srv/ResetEpisode_Request"
RESET_EPISODE_RESPONSE = f"{PACKAGE}/srv/ResetEpisode_Response"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"


def interface_search_path(kind: str) -> list[Path]:
    """Folders searched, in order, for interface files of `kind` ("msg" or "srv")."""
    here = Path(__file__).resolve().parent
    return [here / kind, here.parents[1] / "msg_defs" / kind]


def find_interface_dir(kind: str) -> Path:
    """The first folder of interface_search_path(kind) holding `*.{kind}` files."""
    candidates = interface_search_path(kind)
    for folder in candidates:
        if folder.is_dir() and any(folder.glob(f"*.{kind}")):
            return folder
    searched = ", ".join(str(x) for x in candidates)
    raise MessageDefinitionError(f"no {PACKAGE} .{kind} files found; searched {searched}")


def _split_srv(text: str, path: Path) -> tuple[str, str]:
    lines = text.splitlines()
    separators = [i for i, line in enumerate(lines) if line.strip() == "---"]
    if len(separators) != 1:
        raise MessageDefinitionError(f"{path}: expected exactly one '---' line, found {len(separators)}")
    cut = separators[0]
    return "\n".join(lines[:cut]) + "\n", "\n".join(lines[cut + 1 :]) + "\n"


def interface_definitions() -> dict[str, str]:
    """Full type name -> .msg text, for every message and every service request/response."""
    texts: dict[str, str] = {}
    for path in sorted(find_interface_dir("msg").glob("*.msg")):
        texts[f"{PACKAGE}/msg/{path.stem}"] = path.read_text(encoding="utf-8")
    try:
        srv_dir = find_interface_dir("srv")
    except MessageDefinitionError:
        srv_dir = None
    for path in sorted(srv_dir.glob("*.srv")) if srv_dir else []:
        request, response = _split_srv(path.read_text(encoding="utf-8"), path)
        texts[f"{PACKAGE}/srv/{path.stem}_Request"] = request
        texts[f"{PACKAGE}/srv/{path.stem}_Response"] = response
    return texts


def register_interfaces(store: Typestore) -> Typestore:
    """Register every snce_nav_msgs type in `store` (in place) and return it."""
    parsed: dict = {}
    for name, text in interface_definitions().items():
        # rosbags' parser files every type under "<pkg>/msg/"; parse service parts as messages and keep the
        # "<pkg>/srv/<Name>_Request" key that rosidl gives them.
        as_msg = name.replace("/srv/", "/msg/")
        try:
            parsed.update({name if key == as_msg else key: val for key, val in get_types_from_msg(text, as_msg).items()})
        except Exception as err:  # the PEG parser raises plain exceptions on syntax errors
            raise MessageDefinitionError(f"{name}: cannot parse definition: {err}") from err
    try:
        store.register(parsed)
    except TypesysError as err:
        raise MessageDefinitionError(f"cannot register {PACKAGE} types: {err}") from err
    return store


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """The shared typestore: ROS 2 standard types plus snce_nav_msgs. Treat it as read-only."""
    return register_interfaces(get_typestore(BASE_STORE))
