"""Which action labels a demonstration bag's episodes: the clean expert's, or the executed command.

A bag holds the executed command of every step on ``/cmd_vel``; a bag recorded with exploration noise
(``snce-nav collect --noise``, policy_node's ``action_noise``) also holds the clean expert command on
``/expert/cmd_vel``. ``read_bag`` labels each episode by this rule (``apply_labels``):

1. the episode has ``/expert/cmd_vel``: that is the label;
2. else the bag's metadata says no noise was injected (``"noise": 0``): the executed command is the label,
   exactly the expert's;
3. else the metadata says noise was injected (``"noise"`` > 0): no label (``labels`` None): the executed
   commands are not the expert's, and ``train-bc`` refuses the bag in one line (``missing_reason``);
4. else the metadata says nothing about noise (a bag of another recorder, ``ros2 bag record``, a bag
   written before the writers recorded it): the executed command is the label, on the assumption that no
   noise was injected, and ``train-bc`` prints one ``note:`` line saying so (``assumed_note``).

Offline RL and the Minari export learn from the executed commands themselves, so the rule does not
concern them (``train-rainbow-offline`` refuses a noisy bag: its commands are not Rainbow's actions).

``snce-nav collect``, ``evaluate --record`` (both backends) and recorder_node write ``noise`` (and
``noise_seed``) at the top level of the bag's metadata.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

from snce_nav.sim.episode import EpisodeRecord

def recorded_noise(meta: Mapping[str, Any]) -> float | None:
    """The exploration noise the bag's metadata records (0: none), or None when it records nothing."""
    value = meta.get("noise")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value)


def apply_labels(records: Sequence[EpisodeRecord], meta: Mapping[str, Any]) -> list[EpisodeRecord]:
    """The records, each labelled by the module's rule (in place)."""
    noise = recorded_noise(meta)
    for rec in records:
        if rec.labels is None and rec.actions is not None and not (noise or 0) > 0:
            rec.labels = rec.actions.copy()
    return list(records)


def assumed_note(where: Path | str, meta: Mapping[str, Any], expert_topic: bool) -> str | None:
    """The note for a bag whose executed commands were taken as labels without its metadata saying there was
    no noise (rule 4); None when the rule does not apply."""
    if expert_topic or recorded_noise(meta) is not None:
        return None
    return (f"{where}: no /expert/cmd_vel and its metadata does not say whether exploration noise was injected; "
            "the executed /cmd_vel is taken as the label (exact if no noise was injected)")


def missing_reason(where: Path | str, meta: Mapping[str, Any], seed: int) -> str:
    """One line: why an episode of the bag has no label."""
    return (f"{where}: episode seed={seed} has no clean label: the bag's metadata says exploration noise "
            f"{recorded_noise(meta):g} was injected but the bag holds no /expert/cmd_vel, so its executed "
            "/cmd_vel is not the expert's action (record with policy_node's action_noise or `snce-nav collect "
            "--noise`, which publish the clean command on /expert/cmd_vel)")
