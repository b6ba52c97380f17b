"""``snce-nav bag info BAG``: what a bag holds as a dataset, in the style of ``ros2 bag info``.

``bag_info`` gathers it (a dict, also printed as JSON with ``--json``): the storage (files, sizes, SHA-256
checksums, storage id, ROS distribution, duration, messages), each topic's type and message count, the
dataset (generator, policy, phase, episodes and outcomes, steps, labels and exploration noise, kinematics)
and the simulator configuration recorded with it. A bag cut short is read up to its damage, and says so.
"""
from __future__ import annotations

import hashlib
import warnings
from collections import Counter
from pathlib import Path
from typing import Any

from snce_nav.data.conventions import TOPIC_CMD_VEL, TOPIC_CROWD_STATE, TOPIC_EXPERT_CMD_VEL
from snce_nav.data.errors import BagPartialWarning, BagReadError
from snce_nav.data.labels import recorded_noise
from snce_nav.data.mcap_file import scan_files
from snce_nav.data.reader import bag_files, read_bag, read_metadata


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _topics(files: list[Path], info: dict[str, Any] | None) -> tuple[list[dict[str, Any]], str]:
    """Each topic's name, type, count and serialization; the storage's state ("complete" or the damage)."""
    scan = scan_files(files, summary=False)
    if scan.foreign:
        raise BagReadError(scan.foreign)
    state = "complete" if scan.complete else f"{'truncated' if scan.truncated else 'damaged'}: {scan.problem}"
    counts = Counter(scan.channels[cid].topic for _, _, cid, _ in scan.messages if cid in scan.channels)
    topics = {}
    for c in scan.channels.values():
        schema = scan.schemas.get(c.schema_id)
        topics[c.topic] = {"topic": c.topic, "type": schema.name if schema else "", "count": counts[c.topic],
                           "serialization": c.message_encoding}
    for entry in (info or {}).get("topics_with_message_count", []):
        name = entry["topic_metadata"]["name"]
        topics.setdefault(name, {"topic": name, "type": entry["topic_metadata"]["type"], "count": 0,
                                 "serialization": entry["topic_metadata"].get("serialization_format", "cdr")})
    return sorted(topics.values(), key=lambda t: t["topic"]), state


def bag_info(path: Path | str) -> dict[str, Any]:
    """What the bag at ``path`` holds (see the module's docstring); BagReadError for what is no bag."""
    path = Path(path)
    files, info = bag_files(path)
    meta = read_metadata(path)
    topics, state = _topics(files, info)
    out: dict[str, Any] = {
        "bag": str(path), "state": state, "storage_id": (info or {}).get("storage_identifier", "mcap"),
        "ros_distro": (info or {}).get("ros_distro", ""), "metadata_yaml": info is not None,
        "files": [{"path": f.name, "bytes": f.stat().st_size, "sha256": _sha256(f)} for f in files],
        "topics": topics, "messages": sum(t["count"] for t in topics)}
    if info is not None:
        out["duration_s"] = int((info.get("duration") or {}).get("nanoseconds", 0)) / 1e9
        out["start_ns"] = int((info.get("starting_time") or {}).get("nanoseconds_since_epoch", 0))
    counts = {t["topic"]: t["count"] for t in topics}
    dataset: dict[str, Any] = {k: meta.get(k) for k in ("generator", "policy", "checkpoint", "phase") if meta.get(k)}
    noise = recorded_noise(meta)
    dataset["noise"] = {"noise": noise, "seed": meta.get("noise_seed"), "stream": meta.get("noise_stream"),
                        "recorded": "noise" in meta}
    dataset["kinematics"] = meta.get("bag", {}).get("kinematics", "holonomic")
    if TOPIC_CROWD_STATE not in counts:
        dataset["episodes"] = None
        dataset["problem"] = f"not a crowd bag: no {TOPIC_CROWD_STATE} topic"
    else:
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", BagPartialWarning)
                episodes = read_bag(path, allow_partial=True)
            if caught:
                dataset["partial"] = str(caught[-1].message)
        except BagReadError as err:
            episodes, dataset["problem"] = [], str(err)
        steps = [e.steps for e in episodes]
        dataset["episodes"] = len(episodes)
        dataset["outcomes"] = dict(Counter(e.outcome.label for e in episodes))
        dataset["steps"] = {"total": sum(steps), "min": min(steps, default=0), "max": max(steps, default=0),
                            "mean": round(sum(steps) / len(steps), 2) if steps else 0.0}
        if episodes:
            dataset["seeds"] = {"first": episodes[0].seed, "last": episodes[-1].seed}
        expert = counts.get(TOPIC_EXPERT_CMD_VEL, 0)
        if expert:
            source = f"{TOPIC_EXPERT_CMD_VEL} (clean expert commands)"
        elif noise is None:
            source = f"{TOPIC_CMD_VEL} (executed; the metadata does not say whether noise was injected)"
        elif noise > 0:
            source = f"none: noise {noise:g} was injected and the bag holds no {TOPIC_EXPERT_CMD_VEL}"
        else:
            source = f"{TOPIC_CMD_VEL} (executed, no noise: exactly the expert's)"
        dataset["labels"] = {"source": source, "labelled_episodes": sum(e.labels is not None for e in episodes),
                             "expert_messages": expert}
    out["dataset"] = dataset
    out["sim_config"] = meta.get("sim_config")
    return out


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} GiB"


def format_info(info: dict[str, Any]) -> str:
    """``bag_info``'s dict as ``ros2 bag info``-style text."""
    rows: list[tuple[str, str]] = []
    add = lambda key, value: rows.append((key, str(value)))  # noqa: E731
    add("Files:", "  ".join(f["path"] for f in info["files"]))
    add("Bag size:", _size(sum(f["bytes"] for f in info["files"])))
    add("Storage id:", info["storage_id"] + ("" if info["metadata_yaml"] else " (no metadata.yaml)"))
    if info["ros_distro"]:
        add("ROS Distro:", info["ros_distro"])
    if "duration_s" in info:
        add("Duration:", f"{info['duration_s']:.3f}s")
    add("Messages:", info["messages"])
    add("State:", info["state"])
    lines = [f"{k:<19}{v}" for k, v in rows]
    width = max((len(t["topic"]) for t in info["topics"]), default=0)
    for i, t in enumerate(info["topics"]):
        lines.append(f"{'Topic information: ' if i == 0 else ' ' * 19}Topic: {t['topic']:<{width}} | Type: {t['type']} | "
                     f"Count: {t['count']} | Serialization Format: {t['serialization']}")
    d = info["dataset"]
    lines.append("Dataset:")
    ds: list[tuple[str, str]] = []
    for key in ("generator", "policy", "checkpoint", "phase"):
        if key in d:
            ds.append((key.capitalize() + ":", str(d[key])))
    if d.get("episodes") is None:
        ds.append(("Episodes:", d.get("problem", "none")))
    else:
        outcomes = ", ".join(f"{k} {v}" for k, v in sorted(d["outcomes"].items()))
        ds.append(("Episodes:", f"{d['episodes']}" + (f" ({outcomes})" if outcomes else "")))
        if "seeds" in d:
            ds.append(("Seeds:", f"{d['seeds']['first']} .. {d['seeds']['last']}"))
        s = d["steps"]
        ds.append(("Steps:", f"{s['total']} (min {s['min']}, mean {s['mean']}, max {s['max']})"))
        ds.append(("Labels:", f"{d['labels']['source']}; {d['labels']['labelled_episodes']} of {d['episodes']} "
                              "episodes labelled"))
    n = d["noise"]
    ds.append(("Noise:", "not recorded" if not n["recorded"] else
               (f"{n['noise']:g} (seed {n['seed']}" + (f", stream {n['stream']})" if n["stream"] else ")"))
               if n["noise"] is not None else "unknown"))
    ds.append(("Kinematics:", d["kinematics"]))
    for key in ("partial", "problem"):
        if key in d and d.get("episodes") is not None:
            ds.append((key.capitalize() + ":", d[key]))
    lines += [f"  {k:<17}{v}" for k, v in ds]
    config = info.get("sim_config")
    lines.append("Simulator:         " + ("not recorded" if not config else
                                          " ".join(f"{k}={v}" for k, v in sorted(config.items()))))
    for i, f in enumerate(info["files"]):
        lines.append(f"{'Checksums:' if i == 0 else '':<19}sha256 {f['sha256']}  {f['path']}")
    return "\n".join(lines)
