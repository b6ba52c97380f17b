"""Prioritized n-step replay for Rainbow, keeping each transition's futures for Social-NCE.

- ``SumTree``: priorities in a binary tree of partial sums, so sampling in proportion to priority and
  updating a priority both cost O(log capacity); batched over many indices at once with numpy.
- ``episode_transitions``: a finished episode's n-step transitions (R^(n), the state n steps on, the
  discount to bootstrap with) and, for every step, the robot's and the humans' positions 1..H steps on
  (goal frame of the step, relative to the robot), the positives and negatives of Social-NCE.
- ``PrioritizedReplay``: the project's ring buffer (``snce_nav.rl.buffer.ReplayBuffer``) for the
  fields plus a sum tree over its slots (Schaul et al., 2016: p = (loss + eps)^omega, new entries at
  the largest priority seen, importance weights (size * P(i))^-beta / max).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from snce_nav.rl.buffer import ReplayBuffer, ReplayError
from snce_nav.policies.sarl import JOINT_STATE_DIM, goal_frame, to_goal_frame


class SumTree:
    """Non-negative priorities of ``capacity`` leaves; ``find`` maps prefix sums to leaves."""

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self.leaves = 1 << max(0, (self.capacity - 1).bit_length())  # a power of two >= capacity
        self.tree = np.zeros(2 * self.leaves)  # node k has children 2k, 2k + 1; leaves at leaves + i; root 1

    @property
    def total(self) -> float:
        return float(self.tree[1])

    def get(self, idx: np.ndarray) -> np.ndarray:
        return self.tree[self.leaves + np.asarray(idx)]

    def update(self, idx: np.ndarray, priority: np.ndarray) -> None:
        """Set the priorities of leaves ``idx`` (a repeated index keeps its last value) and refresh the sums."""
        idx = np.asarray(idx, dtype=np.int64)
        priority = np.asarray(priority, dtype=np.float64)
        if np.any(~np.isfinite(priority)) or np.any(priority < 0):
            raise ReplayError("priorities must be finite and >= 0")
        node = self.leaves + idx
        self.tree[node] = priority
        node = np.unique(node[node > 1] // 2)
        while len(node):
            self.tree[node] = self.tree[2 * node] + self.tree[2 * node + 1]
            node = np.unique(node[node > 1] // 2)

    def find(self, mass: np.ndarray) -> np.ndarray:
        """Leaf index of each prefix mass in [0, total): the leaf i with sum(p_<i) <= mass < sum(p_<=i)."""
        mass = np.asarray(mass, dtype=np.float64).copy()
        node = np.ones(len(mass), dtype=np.int64)
        while node[0] < self.leaves:
            left = 2 * node
            go_right = mass >= self.tree[left]
            mass = np.where(go_right, mass - self.tree[left], mass)
            node = np.where(go_right, left + 1, left)
        leaf = node - self.leaves
        # rounding can step past the last non-zero leaf; fall back to the last leaf with priority
        bad = self.tree[node] <= 0
        if bad.any():
            nonzero = np.flatnonzero(self.tree[self.leaves:self.leaves + self.capacity] > 0)
            leaf[bad] = nonzero[np.searchsorted(nonzero, leaf[bad]).clip(max=len(nonzero) - 1)]
        return leaf


def episode_transitions(states: np.ndarray, masks: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                        robot_pos: np.ndarray, human_pos: np.ndarray, robot_goal: np.ndarray, terminal: bool,
                        n: int, gamma: float, horizons: Sequence[int]) -> dict[str, np.ndarray]:
    """The T transitions of one finished episode.

    states: (T+1, N, 13) rotated joint states s_0..s_T (s_T after the last action); masks (T+1, N);
    actions (T,) indices; rewards (T,); robot_pos (T+1, 2); human_pos (T+1, N, 2); robot_goal (2,);
    ``terminal``: the episode ended in a collision or at the goal (no value after it); a timeout is
    not terminal, so its last transitions bootstrap from s_T (the state holds no clock).
    Returns per transition t: state, mask, action, reward = sum_{k<n, t+k<T} gamma^k r_{t+k},
    next_state = s_min(t+n, T), discount = gamma^(min(t+n, T) - t) (0 if that is s_T of a terminal
    episode), robot_future (H, 2) and human_future (H, N, 2) in the goal frame of step t relative to
    the robot at t, future_mask (H,) (t + h <= T).
    """
    T = len(rewards)
    t = np.arange(T)
    end = np.minimum(t + n, T)
    powers = gamma ** np.arange(n)
    padded = np.concatenate([rewards, np.zeros(n)])
    ret = np.stack([padded[t + k] for k in range(n)], axis=1) @ powers  # (T,)
    discount = gamma ** (end - t).astype(np.float64)
    if terminal:
        discount = np.where(end == T, 0.0, discount)
    cos, sin = goal_frame(robot_pos[:T], np.broadcast_to(robot_goal, (T, 2)))
    H, N = len(horizons), human_pos.shape[1]
    robot_future = np.zeros((T, H, 2))
    human_future = np.zeros((T, H, N, 2))
    future_mask = np.zeros((T, H), dtype=bool)
    for k, h in enumerate(horizons):
        idx = np.minimum(t + h, T)
        future_mask[:, k] = t + h <= T
        robot_future[:, k] = to_goal_frame(robot_pos[idx] - robot_pos[:T], cos, sin)
        human_future[:, k] = to_goal_frame(human_pos[idx] - robot_pos[:T, None], cos[:, None], sin[:, None])
    return {"state": states[:T], "mask": masks[:T], "action": actions, "reward": ret, "next_state": states[end],
            "next_mask": masks[end], "discount": discount, "robot_future": robot_future,
            "human_future": human_future, "future_mask": future_mask}


def transition_fields(human_num: int, horizons: int) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
    """The replay's fields for N humans and H Social-NCE horizons."""
    N, H = human_num, horizons
    return {"state": ((N, JOINT_STATE_DIM), torch.float32), "mask": ((N,), torch.bool),
            "action": ((), torch.int64), "reward": ((), torch.float32),
            "next_state": ((N, JOINT_STATE_DIM), torch.float32), "next_mask": ((N,), torch.bool),
            "discount": ((), torch.float32), "robot_future": ((H, 2), torch.float32),
            "human_future": ((H, N, 2), torch.float32), "future_mask": ((H,), torch.bool)}


class PrioritizedReplay:
    """Transitions in a ring of ``capacity`` slots, sampled in proportion to priority^omega."""

    def __init__(self, capacity: int, human_num: int, horizons: int, omega: float = 0.5, eps: float = 1e-6) -> None:
        self.buffer = ReplayBuffer(capacity, transition_fields(human_num, horizons))
        self.tree = SumTree(capacity)
        self.omega, self.eps = float(omega), float(eps)
        self.max_priority = 1.0

    def __len__(self) -> int:
        return len(self.buffer)

    def add(self, transitions: dict[str, np.ndarray]) -> None:
        """Store transitions (one array per field, equal lengths) at the largest priority seen so far."""
        n = len(transitions["action"])
        if n == 0:
            return
        slots = (self.buffer.next + np.arange(n)) % self.buffer.capacity
        self.buffer.add(**{k: torch.as_tensor(np.ascontiguousarray(v)) for k, v in transitions.items()})
        if n > self.buffer.capacity:
            slots = slots[-self.buffer.capacity:]
        self.tree.update(slots, np.full(len(slots), self.max_priority ** self.omega))

    def sample(self, batch_size: int, beta: float, rng: np.random.Generator) -> tuple[np.ndarray, dict, torch.Tensor]:
        """Stratified proportional sampling: one draw from each of ``batch_size`` equal slices of the total.
        Returns (slots, batch, importance weights (batch_size,) normalized by their max)."""
        if len(self) == 0:
            raise ReplayError("sample() from an empty replay")
        total = self.tree.total
        bounds = np.arange(batch_size + 1) * (total / batch_size)
        mass = rng.uniform(bounds[:-1], bounds[1:])
        slots = self.tree.find(np.minimum(mass, np.nextafter(total, 0)))
        prob = self.tree.get(slots) / total
        weights = (len(self) * prob) ** -beta
        weights = weights / weights.max()
        return slots, self.buffer.get(torch.from_numpy(slots)), torch.as_tensor(weights, dtype=torch.float32)

    def update_priorities(self, slots: np.ndarray, loss: torch.Tensor | np.ndarray) -> None:
        loss = np.asarray(loss, dtype=np.float64)
        self.max_priority = max(self.max_priority, float(loss.max()) + self.eps)
        self.tree.update(slots, (loss + self.eps) ** self.omega)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self, data: bool = True) -> dict[str, torch.Tensor]:
        """Everything needed to resume, as tensors (loadable with weights_only=True); without ``data`` only the
        priorities and counters (for a replay whose transitions are rebuilt as they were, as offline)."""
        return {**({f"data.{k}": v for k, v in self.buffer.data.items()} if data else {}),
                "tree": torch.from_numpy(self.tree.tree.copy()),
                "counters": torch.tensor([self.buffer.size, self.buffer.next, self.buffer.added]),
                "max_priority": torch.tensor(self.max_priority, dtype=torch.float64)}

    def load_state_dict(self, state: dict[str, torch.Tensor], data: bool = True) -> None:
        """``state_dict``'s state back; without ``data`` the transitions stay, and must be as many as saved."""
        if not data:
            counters = [int(x) for x in state["counters"]]
            if counters != [self.buffer.size, self.buffer.next, self.buffer.added]:
                raise ReplayError(f"replay of {counters[0]} transitions saved, {self.buffer.size} here (another "
                                  "dataset)")
        for k, v in self.buffer.data.items() if data else ():
            saved = state[f"data.{k}"]
            if saved.shape != v.shape or saved.dtype != v.dtype:
                raise ReplayError(f"replay field {k}: saved {tuple(saved.shape)} {saved.dtype}, "
                                  f"expected {tuple(v.shape)} {v.dtype}")
            v.copy_(saved)
        if state["tree"].shape != (len(self.tree.tree),):
            raise ReplayError("replay sum tree of another capacity")
        self.tree.tree[:] = state["tree"].numpy()
        self.buffer.size, self.buffer.next, self.buffer.added = (int(x) for x in state["counters"])
        self.max_priority = float(state["max_priority"])
