"""SARL (Chen et al., ICRA 2019, as in CrowdNav): a value network over robot-centric joint states with
social attention, and a one-step lookahead policy batched over episodes and 81 actions: CrowdNav's holonomic set,
or its unicycle set for a differential-drive robot (``sarl-unicycle``).

Two lookahead modes differ only in the next human states fed to the value network:
- ``oracle``: the humans' true next states (``obs.human_next_vel``, privileged; CrowdNav's default,
  which asks the environment through ``onestep_lookahead``),
- ``constant-velocity``: every human keeps its current velocity for one step (deployable).
Both score an action with the simulator's own step rules (swept collision, goal, timeout, discomfort),
which need only the current state.
"""
from __future__ import annotations

import functools
from enum import Enum
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from snce_nav.policies.base import decide_with_crowd
from snce_nav.policies import single
from snce_nav.policies.layers import (JOINT_STATE_DIM, SELF_STATE_DIM, load_checked_state_dict, mlp, onednn_available,
                                     onednn_linear)
from snce_nav.policies.registry import CHECKPOINT_DIR, register_policy
from snce_nav.sim import rules
from snce_nav.sim.config import Kinematics, SimConfig
from snce_nav.sim.crowd_sim import CrowdObservation

SPEED_SAMPLES = 5
ROTATION_SAMPLES = 16
NUM_ACTIONS = 1 + SPEED_SAMPLES * ROTATION_SAMPLES  # stop + speeds x headings = 81
DEFAULT_CHECKPOINT = CHECKPOINT_DIR / "sarl.pt"
UNICYCLE_CHECKPOINT = CHECKPOINT_DIR / "sarl-unicycle.pt"
# candidate states per value-network call: chunks of about 512 states keep each layer's activations in the
# cache (2.8x faster at B = 500 than 16,384; benchmarks/sarl_chunks.py: the values move in float32's last digits,
# no decision changes); a batch is cut into equal chunks, so no chunk is a small remainder
_LOOKAHEAD_CHUNK = 512
# the value pass's linear layers: oneDNN's product from 500 rows (layers.onednn_linear: a 1.3-1.4x faster batched
# lookahead here, no episode changed on the cases of benchmarks/onednn_products.py; one observation's 405 rows
# keep F.linear), F.linear where torch has no oneDNN
LOOKAHEAD_PRODUCT: Callable = onednn_linear if onednn_available() else F.linear


class LookaheadMode(str, Enum):
    """Which next human states the lookahead feeds to the value network."""

    ORACLE = "oracle"
    CONSTANT_VELOCITY = "constant-velocity"


class SarlCheckpointError(ValueError):
    """A SARL checkpoint file that cannot be loaded into the value network (says which file and why)."""


# ---------------------------------------------------------------------------------------- states
def goal_frame(robot_pos: np.ndarray, robot_goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of the rotation whose x-axis points from the robot to its goal. (...,2) -> (...,), (...,)."""
    d = robot_goal - robot_pos
    rot = np.arctan2(d[..., 1], d[..., 0])
    return np.cos(rot), np.sin(rot)


def to_goal_frame(v: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """World vectors (..., 2) into the goal frame; cos, sin broadcast against v[..., 0]."""
    return np.stack([v[..., 0] * cos + v[..., 1] * sin, v[..., 1] * cos - v[..., 0] * sin], axis=-1)


def from_goal_frame(v: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """Inverse of ``to_goal_frame``."""
    return np.stack([v[..., 0] * cos - v[..., 1] * sin, v[..., 0] * sin + v[..., 1] * cos], axis=-1)


def rotate_joint_state(
    robot_pos: np.ndarray,
    robot_vel: np.ndarray,
    robot_goal: np.ndarray,
    robot_radius: np.ndarray,
    robot_v_pref: np.ndarray,
    human_pos: np.ndarray,
    human_vel: np.ndarray,
    human_radius: np.ndarray,
    human_mask: np.ndarray | None = None,
    robot_theta: np.ndarray | None = None,
) -> np.ndarray:
    """CrowdNav's rotated joint state, one 13-d row per human, in the frame whose x-axis points to the goal.

    robot_pos, robot_vel, robot_goal: (..., 2); robot_radius, robot_v_pref: (...,);
    human_pos, human_vel: (..., N, 2); human_radius, human_mask: (..., N) -> (..., N, 13) float32.
    theta is the robot's heading in the goal frame for a unicycle robot (``robot_theta`` given: (...,)), 0 for
    a holonomic one (None), as CrowdNav's rotate. Rows of absent humans (mask False) keep the robot part and
    zeros.
    """
    to_goal = robot_goal - robot_pos
    rot = np.arctan2(to_goal[..., 1], to_goal[..., 0])
    cos, sin = np.cos(rot)[..., None], np.sin(rot)[..., None]  # (..., 1): broadcast over humans
    dg = np.hypot(to_goal[..., 0], to_goal[..., 1])
    rel = human_pos - robot_pos[..., None, :]  # (..., N, 2)
    px1 = rel[..., 0] * cos + rel[..., 1] * sin
    shape = px1.shape  # (..., N), robot and human leading dims broadcast
    # each entry computed in float64 and stored into the float32 rows (the cast of astype, without the float64
    # copy of the whole state)
    out = np.empty(shape + (JOINT_STATE_DIM,), dtype=np.float32)
    out[..., 6] = px1
    out[..., 7] = rel[..., 1] * cos - rel[..., 0] * sin
    out[..., 8] = human_vel[..., 0] * cos + human_vel[..., 1] * sin
    out[..., 9] = human_vel[..., 1] * cos - human_vel[..., 0] * sin
    out[..., 10] = human_radius
    out[..., 11] = np.hypot(rel[..., 0], rel[..., 1])
    radius = np.broadcast_to(robot_radius, dg.shape)
    out[..., 12] = radius[..., None] + human_radius
    if human_mask is not None:
        out[..., SELF_STATE_DIM:][~np.broadcast_to(human_mask, shape)] = 0.0
    out[..., 0] = dg[..., None]
    out[..., 1] = np.broadcast_to(robot_v_pref, dg.shape)[..., None]
    out[..., 2] = 0.0 if robot_theta is None else (np.broadcast_to(robot_theta, dg.shape) - rot)[..., None]
    out[..., 3] = radius[..., None]
    out[..., 4] = robot_vel[..., 0:1] * cos + robot_vel[..., 1:2] * sin
    out[..., 5] = robot_vel[..., 1:2] * cos - robot_vel[..., 0:1] * sin
    return out


def observation_state(obs: CrowdObservation, unicycle: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The rotated joint state of the current observation: (B, N, 13) float32 and the mask (B, N)."""
    state = rotate_joint_state(obs.robot_pos, obs.robot_vel, obs.robot_goal, obs.robot_radius, obs.robot_v_pref,
                               obs.human_pos, obs.human_vel, obs.human_radius, obs.human_mask,
                               robot_theta=obs.robot_theta if unicycle else None)
    return state, obs.human_mask.copy()


def _speeds() -> np.ndarray:
    """CrowdNav's 5 speeds at v_pref 1: (e^((i+1)/5) - 1)/(e - 1)."""
    return (np.exp((np.arange(SPEED_SAMPLES) + 1) / SPEED_SAMPLES) - 1) / (np.e - 1)


def holonomic_actions(v_pref: np.ndarray | float) -> np.ndarray:
    """CrowdNav's 81 holonomic actions, world frame: stop, then for each heading k*2pi/16 the 5 speeds
    (e^((i+1)/5) - 1)/(e - 1) * v_pref. v_pref: (...,) -> (..., 81, 2)."""
    return _unit_holonomic_actions() * np.asarray(v_pref, dtype=np.float64)[..., None, None]


@functools.lru_cache(maxsize=1)
def _unit_holonomic_actions() -> np.ndarray:
    """The 81 holonomic actions at v_pref 1 (81, 2), computed once (read-only)."""
    speeds = _speeds()  # (5,) at v_pref 1
    headings = np.linspace(0, 2 * np.pi, ROTATION_SAMPLES, endpoint=False)  # (16,)
    unit = np.stack([np.outer(np.cos(headings), speeds), np.outer(np.sin(headings), speeds)], axis=-1)
    unit = np.concatenate([np.zeros((1, 2)), unit.reshape(-1, 2)], axis=0)  # heading-major, as itertools.product
    unit.flags.writeable = False
    return unit


def unicycle_actions(v_pref: np.ndarray | float, rotation_limit: float) -> np.ndarray:
    """CrowdNav's 81 unicycle actions (v, rotation): stop, then for each of 16 rotations evenly from
    -rotation_limit to +rotation_limit (ends included) the 5 speeds of ``holonomic_actions``.
    v_pref: (...,) -> (..., 81, 2)."""
    v_pref = np.asarray(v_pref, dtype=np.float64)
    speeds = _speeds()
    rotations = np.linspace(-rotation_limit, rotation_limit, ROTATION_SAMPLES)
    speed = np.concatenate([[0.0], np.tile(speeds, ROTATION_SAMPLES)]) * v_pref[..., None]  # rotation-major
    rotation = np.broadcast_to(np.concatenate([[0.0], np.repeat(rotations, SPEED_SAMPLES)]), speed.shape)
    return np.stack([speed, rotation], axis=-1)


def policy_actions(config: SimConfig, v_pref: np.ndarray | float) -> np.ndarray:
    """The 81 actions of the robot's kinematics (the sim's action form): (..., 81, 2)."""
    if config.kinematics is Kinematics.UNICYCLE:
        return unicycle_actions(v_pref, config.rotation_limit)
    return holonomic_actions(v_pref)


# ---------------------------------------------------------------------------------------- network
class SarlValueNetwork(nn.Module):
    """V(joint state): per-human embedding (mlp1), interaction feature (mlp2), attention score from
    [e_i, mean_j e_j] (softmax over present humans), then mlp3 on [self state, attended feature].

    Layer names, sizes and the order of mlp3's input are CrowdNav's (mlp1 150-100, mlp2 100-50,
    attention 100-100-1, mlp3 150-100-100-1 on the 6 self-state entries followed by the 50 attended
    features), so a state_dict of its ``ValueNetwork`` loads here and computes the same function.
    """

    def __init__(self) -> None:
        super().__init__()
        self.mlp1 = mlp(JOINT_STATE_DIM, [150, 100], last_relu=True)
        self.mlp2 = mlp(100, [100, 50])
        self.attention = mlp(2 * 100, [100, 100, 1])
        self.mlp3 = mlp(50 + SELF_STATE_DIM, [150, 100, 100, 1])

    def forward(self, state: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """state: (B, N, 13), mask: (B, N) bool (None: all present) -> value (B,)."""
        B, N, _ = state.shape
        if mask is None:
            mask = torch.ones(B, N, dtype=torch.bool, device=state.device)
        embedding = self.mlp1(state)  # (B, N, 100)
        weights = self.attention_weights(embedding, mask)  # (B, N)
        feature = self.mlp2(embedding)  # (B, N, 50)
        attended = (weights.unsqueeze(-1) * feature).sum(1)  # (B, 50)
        return self.mlp3(torch.cat([state[:, 0, :SELF_STATE_DIM], attended], dim=1)).squeeze(-1)

    def attention_weights(self, embedding: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Softmax attention over the present humans (B, N) from their mlp1 embeddings (B, N, 100);
        absent humans get weight 0, and a state without humans all zeros."""
        present = mask.unsqueeze(-1).to(embedding.dtype)
        global_state = (embedding * present).sum(1) / present.sum(1).clamp(min=1.0)  # (B, 100) mean of present
        # attention layer 1 on concat[e_i, g] = W_e e_i + W_g g + b: the g term once per state, not per human
        first = self.attention[0]
        hidden = F.linear(embedding, first.weight[:, :100], first.bias) + F.linear(global_state, first.weight[:, 100:]).unsqueeze(1)
        scores = self.attention[1:](F.relu(hidden)).squeeze(-1)  # (B, N)
        # a large negative (not -inf) keeps a state without humans finite: its weights are all zero
        return torch.softmax(scores.masked_fill(~mask, -1e9), dim=1) * mask.to(scores.dtype)


# ---------------------------------------------------------------------------------------- policy
class SarlPolicy:
    """One-step lookahead over the 81 actions with a SARL value network, batched over episodes.

    value(a) = r(s, a) + gamma^(dt * v_pref) * V(s'_a), s'_a: the robot moved by a (velocity a) and the
    humans' next states (true ones in oracle mode, constant velocity otherwise). The first best action
    wins ties. ``epsilon`` (a float or one per episode) picks a uniformly random action instead, for
    exploration during training.
    """

    def __init__(self, model: SarlValueNetwork, mode: LookaheadMode | str = LookaheadMode.ORACLE,
                 epsilon: float | np.ndarray = 0.0, rng: np.random.Generator | None = None,
                 kinematics: Kinematics | str = Kinematics.HOLONOMIC, name: str | None = None,
                 product: Callable | None = None) -> None:
        self.model = model
        self.product = product or LOOKAHEAD_PRODUCT  # the value pass's linear layers
        self.mode = LookaheadMode(mode)
        self.kinematics = Kinematics(kinematics)
        default = "sarl" if self.mode is LookaheadMode.ORACLE else "sarl-cv"
        if self.kinematics is Kinematics.UNICYCLE:
            default = "sarl-unicycle" if self.mode is LookaheadMode.CONSTANT_VELOCITY else "sarl-unicycle-oracle"
        self.name = name or default
        self.privileged = self.mode is LookaheadMode.ORACLE
        self.epsilon = epsilon
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.config: SimConfig | None = None
        self._weights_of: nn.Module | None = None  # the module whose tensors _weights holds
        self._weights: single.Weights | None = None

    def reset(self, config: SimConfig, batch_size: int) -> None:
        if config.kinematics is not self.kinematics:
            other = "sarl-unicycle" if self.kinematics is Kinematics.HOLONOMIC else "sarl"
            raise ValueError(f"the {self.name} policy has {self.kinematics.value} actions only "
                             f"(kinematics='{self.kinematics.value}'; for {config.kinematics.value} use {other})")
        self.config = config

    def _value_function(self):
        """V(states, masks) for the lookahead: ``single.sarl_values`` on a SarlValueNetwork's own tensors (an
        update in place, as the optimizer and load_state_dict make, is seen; read again when ``model`` is another
        module), any other value module called as it is."""
        if type(self.model) is not SarlValueNetwork:
            return self.model
        if self._weights_of is not self.model:
            self._weights_of, self._weights = self.model, single.Weights(self.model, self.product)
        return lambda states, masks: single.sarl_values(self._weights, states, masks)

    def _require_config(self) -> SimConfig:
        if self.config is None:
            raise RuntimeError("SarlPolicy.act called before reset(config, batch_size)")
        return self.config

    def next_human_states(self, obs: CrowdObservation) -> tuple[np.ndarray, np.ndarray]:
        """Humans' (position, velocity) after the coming step as this mode predicts them: (B, N, 2) each."""
        dt = self._require_config().dt
        if self.mode is LookaheadMode.ORACLE:
            if obs.human_next_vel is None:
                raise ValueError("oracle lookahead needs obs.human_next_vel (privileged); use mode='constant-velocity'")
            vel = obs.human_next_vel
        else:
            vel = obs.human_vel
        return obs.human_pos + vel * dt, vel

    def action_values(self, obs: CrowdObservation) -> tuple[np.ndarray, np.ndarray]:
        """Lookahead value of every action of every episode: (values (B, 81), actions (B, 81, 2)), the actions
        in the sim's form of the robot's kinematics (holonomic: world (vx, vy); unicycle: (v, rotation))."""
        c = self._require_config()
        actions = policy_actions(c, obs.robot_v_pref)  # (B, 81, 2)
        unicycle = self.kinematics is Kinematics.UNICYCLE
        reward, _, _ = rules.step_outcome(
            c, obs.time[:, None], obs.robot_pos[:, None], obs.robot_goal[:, None], obs.robot_theta[:, None],
            obs.robot_radius[:, None], actions, obs.human_pos[:, None], obs.human_vel[:, None],
            obs.human_radius[:, None], obs.human_mask[:, None])  # (B, 81)
        next_pos, next_vel = self.next_human_states(obs)
        B, A, N = actions.shape[0], actions.shape[1], obs.human_pos.shape[1]
        # the robot after each action, as CrowdSim.step moves it (unicycle: turn by r, then move along it)
        theta = obs.robot_theta[:, None]
        vel = rules.robot_velocity(actions, theta, not unicycle)  # (B, 81, 2)
        next_theta = (theta + actions[..., 1]) % (2 * np.pi) if unicycle else None
        next_state = rotate_joint_state(
            obs.robot_pos[:, None] + vel * c.dt, vel, obs.robot_goal[:, None], obs.robot_radius[:, None],
            obs.robot_v_pref[:, None], next_pos[:, None], next_vel[:, None], obs.human_radius[:, None],
            obs.human_mask[:, None], robot_theta=next_theta)  # (B, 81, N, 13)
        states = torch.from_numpy(next_state.reshape(B * A, N, JOINT_STATE_DIM))
        masks = torch.from_numpy(np.repeat(obs.human_mask, A, axis=0))
        value = self._value_function()
        with torch.inference_mode():
            pieces = max(1, round(B * A / _LOOKAHEAD_CHUNK))
            next_value = torch.cat([value(s, m) for s, m in zip(torch.tensor_split(states, pieces),
                                                                torch.tensor_split(masks, pieces))]) \
                if B else torch.zeros(0)
        discount = np.power(c.gamma, c.dt * obs.robot_v_pref)[:, None]  # (B, 1)
        return reward + discount * next_value.double().numpy().reshape(B, A), actions

    def act(self, obs: CrowdObservation) -> np.ndarray:
        """The chosen action per episode (B, 2): world (vx, vy), or (v, rotation) for a unicycle robot;
        finished episodes get (0, 0), an episode with nobody in view the straight path to the goal."""
        return decide_with_crowd(obs, self._require_config(), self._decide)

    def _decide(self, obs: CrowdObservation) -> np.ndarray:
        B = obs.batch_size
        out = np.zeros((B, 2))
        active = np.asarray(obs.active, dtype=bool)
        epsilon = np.broadcast_to(np.asarray(self.epsilon, dtype=np.float64), (B,))
        explore = active & (self.rng.random(B) < epsilon)
        greedy = np.flatnonzero(active & ~explore)
        if len(greedy):
            values, actions = self.action_values(obs.select(greedy))
            out[greedy] = actions[np.arange(len(greedy)), np.argmax(values, axis=1)]
        if explore.any():
            idx = np.flatnonzero(explore)
            choice = self.rng.integers(NUM_ACTIONS, size=len(idx))
            out[idx] = policy_actions(self.config, obs.robot_v_pref[idx])[np.arange(len(idx)), choice]
        return out


# ---------------------------------------------------------------------------------------- loading
def load_value_network(checkpoint: Path | str | None = None) -> SarlValueNetwork:
    """The value network stored at ``checkpoint`` (default: the shipped one), validated, in eval mode."""
    path = Path(checkpoint) if checkpoint is not None else DEFAULT_CHECKPOINT
    model = load_checked_state_dict(path, SarlValueNetwork(), SarlCheckpointError, "a SARL value network",
                                    hint=" (train one with `snce-nav train-sarl`)")
    return model.eval()


def load_sarl(checkpoint: Path | str | None = None, mode: LookaheadMode | str = LookaheadMode.ORACLE,
              kinematics: Kinematics | str = Kinematics.HOLONOMIC) -> SarlPolicy:
    """The SARL lookahead policy with the value network at ``checkpoint`` (default: the shipped one of the
    kinematics: sarl.pt, or sarl-unicycle.pt for the differential-drive robot)."""
    kinematics = Kinematics(kinematics)
    if checkpoint is None and kinematics is Kinematics.UNICYCLE:
        checkpoint = UNICYCLE_CHECKPOINT
    return SarlPolicy(load_value_network(checkpoint), mode=mode, kinematics=kinematics)


register_policy("sarl", lambda checkpoint: load_sarl(checkpoint, LookaheadMode.ORACLE))
register_policy("sarl-cv", lambda checkpoint: load_sarl(checkpoint, LookaheadMode.CONSTANT_VELOCITY))
# the differential-drive robot (kinematics unicycle): constant-velocity lookahead, so it runs on a real robot;
# -oracle: the privileged lookahead of "sarl", the demonstrator of its imitation policy
register_policy("sarl-unicycle", lambda checkpoint: load_sarl(checkpoint, LookaheadMode.CONSTANT_VELOCITY,
                                                              Kinematics.UNICYCLE))
register_policy("sarl-unicycle-oracle", lambda checkpoint: load_sarl(checkpoint, LookaheadMode.ORACLE,
                                                                     Kinematics.UNICYCLE))
