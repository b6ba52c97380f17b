"""A fixed-capacity replay buffer of named tensors: a ring that overwrites the oldest entries.

Written once for every off-policy learner here: SARL stores (state, mask, value) targets,
DQN-style learners store (state, action, reward, next_state, done). Each field has a fixed per-entry
shape and dtype given at construction; entries are added in batches and sampled uniformly.
"""
from __future__ import annotations

from typing import Iterator, Mapping

import torch

FieldSpec = tuple[tuple[int, ...], torch.dtype]  # per-entry shape, dtype


class ReplayError(ValueError):
    """A batch that does not fit the buffer's fields (names which field and what was wrong)."""


class ReplayBuffer:
    """Ring buffer of ``capacity`` entries; ``fields`` maps a name to (per-entry shape, dtype).

    >>> buf = ReplayBuffer(100, {"state": ((5, 13), torch.float32), "value": ((), torch.float32)})
    >>> buf.add(state=torch.zeros(3, 5, 13), value=torch.zeros(3)); len(buf)
    3
    """

    def __init__(self, capacity: int, fields: Mapping[str, FieldSpec], device: str | torch.device = "cpu") -> None:
        if capacity < 1:
            raise ReplayError(f"capacity must be >= 1, got {capacity}")
        if not fields:
            raise ReplayError("a replay buffer needs at least one field")
        self.capacity = int(capacity)
        self.fields = {name: (tuple(shape), dtype) for name, (shape, dtype) in fields.items()}
        self.device = torch.device(device)
        self.data = {name: torch.zeros((self.capacity, *shape), dtype=dtype, device=self.device)
                     for name, (shape, dtype) in self.fields.items()}
        self.size = 0  # entries held
        self.next = 0  # slot of the next entry
        self.added = 0  # entries ever added

    def __len__(self) -> int:
        return self.size

    def add(self, **batch: torch.Tensor) -> None:
        """Append n entries: one tensor (n, *shape) per field, every field present."""
        missing = sorted(set(self.fields) - set(batch))
        unknown = sorted(set(batch) - set(self.fields))
        if missing or unknown:
            raise ReplayError(f"add(): missing fields {missing}, unknown fields {unknown}")
        n = None
        for name, value in batch.items():
            shape, _ = self.fields[name]
            value = torch.as_tensor(value)
            if tuple(value.shape[1:]) != shape:
                raise ReplayError(f"add(): field '{name}' needs entries of shape {shape}, got {tuple(value.shape[1:])}")
            if n is None:
                n = value.shape[0]
            elif value.shape[0] != n:
                raise ReplayError(f"add(): field '{name}' has {value.shape[0]} entries, others have {n}")
        if not n:
            return
        if n > self.capacity:  # only the newest `capacity` entries survive anyway
            batch = {k: torch.as_tensor(v)[-self.capacity:] for k, v in batch.items()}
            self.added += n - self.capacity
            n = self.capacity
        slots = (self.next + torch.arange(n)) % self.capacity
        for name, value in batch.items():
            self.data[name][slots.to(self.device)] = torch.as_tensor(value).to(self.device, self.fields[name][1])
        self.next = int((self.next + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)
        self.added += n

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """``batch_size`` entries drawn uniformly with replacement."""
        if self.size == 0:
            raise ReplayError("sample() from an empty replay buffer")
        idx = torch.randint(self.size, (batch_size,), generator=generator)
        return self.get(idx)

    def get(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """The entries at positions ``idx`` (0 .. len-1, storage order)."""
        idx = idx.to(self.device)
        return {name: value[idx] for name, value in self.data.items()}

    def epoch(self, batch_size: int, generator: torch.Generator | None = None) -> Iterator[dict[str, torch.Tensor]]:
        """One pass over every held entry in a random order, in batches (the last may be smaller)."""
        order = torch.randperm(self.size, generator=generator)
        for start in range(0, self.size, batch_size):
            yield self.get(order[start:start + batch_size])
