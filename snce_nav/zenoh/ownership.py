"""Who may drive a lane: the graph of liveliness tokens a side has seen, and the lanes' owners.

rmw_zenoh's gids are the XXH3-128 hash of the entity's liveliness token (``dialect.entity_gid``), so a gid
found in an attachment names the token, and the token names the Zenoh session (its zid) that declared it.
``Graph`` keeps that map from the tokens a liveliness subscriber reports.

``Ownership`` is a serve's session rule (both sims): one evaluation per lane set at a time. The first client
that resets a lane owns the serve's lanes; a reset of any lane from anyone else is refused with a line naming
the owner (``OWNED``), and a command (cmd_vel) counts only when it comes from the owner. The owner is the client's zid when its gid is one of its tokens' (our client,
a stock rmw_zenoh node), else the bare gid (a client whose gids are random: its reset and its commands cannot
be tied to one another, so such an owner's lane takes commands only from senders no token names). Ownership
ends when every token of the owner's session is gone (it finished, or its session died) or after ``timeout``
seconds without a reset or command from it, so a crashed client never blocks a serve for long. A client's
first reset may arrive before its tokens do (a loaded machine): it is owned by the bare gid until the token
arrives, then by the token's session, so the same client's next reset is not refused.

Thread-safe (the bridge calls it from Zenoh's and its reset workers' threads).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import zenoh

from snce_nav.zenoh import dialect as dl

OWNED = "lane in use"  # the start of a refused reset's error reply; the client turns it into one line


class Graph:
    """gid -> token of the liveliness tokens seen (put and deleted as the subscriber reports them)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tokens: dict[bytes, dict] = {}
        self._by_zid: dict[str, set[bytes]] = {}
        self._publishers: dict[str, frozenset] = {}  # by topic, rebuilt after each change (every sample asks)

    def put(self, key: str) -> None:
        info = dl.parse_token(key)
        if info is None:
            return
        gid = dl.entity_gid(key)
        with self._lock:
            self._tokens[gid] = info
            self._by_zid.setdefault(info["zid"], set()).add(gid)
            self._publishers.clear()

    def delete(self, key: str) -> str | None:
        """Forget the token; the zid whose last token this was (its session is gone), else None."""
        info = dl.parse_token(key)
        if info is None:
            return None
        gid = dl.entity_gid(key)
        with self._lock:
            self._tokens.pop(gid, None)
            self._publishers.clear()
            left = self._by_zid.get(info["zid"], set())
            left.discard(gid)
            if left:
                return None
            self._by_zid.pop(info["zid"], None)
        return info["zid"]

    def on_sample(self, sample) -> str | None:
        """A liveliness sample: put or delete its token; the zid that left, if any."""
        key = str(sample.key_expr)
        if sample.kind == zenoh.SampleKind.DELETE:
            return self.delete(key)
        self.put(key)
        return None

    def token(self, gid: bytes) -> dict | None:
        with self._lock:
            return self._tokens.get(bytes(gid))

    def identity(self, gid: bytes) -> tuple[str, bool]:
        """The session behind ``gid``: (zid, True) when a token hashes to it, else (gid in hex, False)."""
        info = self.token(gid)
        return (info["zid"], True) if info is not None else (bytes(gid).hex(), False)

    def publishers(self, fq_name: str) -> frozenset:
        """The gids of the publisher tokens of topic ``fq_name``."""
        with self._lock:
            found = self._publishers.get(fq_name)
            if found is None:
                found = self._publishers[fq_name] = frozenset(
                    g for g, t in self._tokens.items()
                    if t["kind"] is dl.EntityKind.PUBLISHER and t.get("name") == fq_name)
            return found


@dataclass
class _Owner:
    identity: str
    verified: bool  # identity is a zid (its gids are its tokens'), not a bare gid
    last_seen: float
    gid: bytes = b""  # the gid of the reset that made it the owner


@dataclass
class _LaneFigures:
    refused_resets: int = 0
    foreign_commands: int = 0  # valid commands from someone other than the owner: dropped
    owners: int = 0  # how many owners the lane had


@dataclass
class Ownership:
    """The owner of the ``lanes`` lanes (see the module docstring)."""

    lanes: int
    graph: Graph
    timeout: float = 30.0
    clock: Callable[[], float] = time.monotonic
    _owner: _Owner | None = None
    _lanes: list = field(default_factory=list)
    _clients: dict = field(default_factory=dict)  # identity -> {"resets": n, "commands": [per lane]}
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self._lanes = [_LaneFigures() for _ in range(self.lanes)]

    def _client(self, identity: str) -> dict:
        if identity not in self._clients:
            if len(self._clients) >= 64:  # a long-running serve keeps the latest clients' figures
                self._clients.pop(next(iter(self._clients)))
            self._clients[identity] = {"resets": 0, "commands": [0] * self.lanes}
        return self._clients[identity]

    def _resolved_owner(self) -> _Owner | None:
        """The owner, its identity settled: an owner whose reset came before its token reached this side was
        named by the bare gid; once the token is here it is the token's session (under the lock)."""
        owner = self._owner
        if owner is not None and not owner.verified:
            identity, verified = self.graph.identity(owner.gid)
            if verified:
                owner.identity, owner.verified = identity, True
        return owner

    def claim(self, lane: int, gid: bytes) -> str | None:
        """A reset of ``lane`` from ``gid``: None when it may go on (the lane is now its), else the refusal."""
        identity, verified = self.graph.identity(gid)
        now = self.clock()
        with self._lock:
            owner = self._resolved_owner()
            if owner is not None and owner.identity != identity:
                self._lanes[lane].refused_resets += 1
                return (f"{OWNED}: lane {lane} is owned by client {owner.identity} (an evaluation of another client "
                        f"is running; ownership ends when that client finishes, its session closes, or after "
                        f"{self.timeout:g} s without a reset or command from it)")
            if owner is None:
                self._owner = _Owner(identity, verified, now, bytes(gid))
                for figures in self._lanes:
                    figures.owners += 1
            else:
                owner.last_seen = now
            self._client(identity)["resets"] += 1
        return None

    def accepts(self, lane: int, gid: bytes) -> bool:
        """A command on ``lane`` from ``gid``: whether it may step the lane (the owner's, or no owner)."""
        identity, verified = self.graph.identity(gid)
        with self._lock:
            owner = self._resolved_owner()
            ok = owner is None or (owner.identity == identity if owner.verified else not verified)
            if not ok:
                self._lanes[lane].foreign_commands += 1
                return False
            if owner is not None:
                owner.last_seen = self.clock()
                self._client(owner.identity)["commands"][lane] += 1
        return True

    def owner(self) -> str | None:
        with self._lock:
            return self._owner.identity if self._owner is not None else None

    def release(self, identity: str) -> list[int]:
        """The session ``identity`` left: if it owned the lanes, they are free (their numbers returned)."""
        with self._lock:
            owner = self._resolved_owner()
            if owner is None or owner.identity != identity:
                return []
            self._owner = None
        return list(range(self.lanes))

    def expire(self) -> list[int]:
        """Free the lanes if their owner was silent for ``timeout`` seconds."""
        with self._lock:
            if self._owner is None or self.clock() - self._owner.last_seen <= self.timeout:
                return []
            self._owner = None
        return list(range(self.lanes))

    def figures(self) -> dict:
        with self._lock:
            owner = self._owner.identity if self._owner is not None else None
            return {"owner_timeout_s": self.timeout, "owner": owner, "owners": [owner] * self.lanes,
                    "per_lane": [vars(f).copy() for f in self._lanes],
                    "clients": {i: {"resets": c["resets"], "commands": list(c["commands"])}
                                for i, c in self._clients.items()}}
