"""The imitation policy of the Social-NCE experiments: a SARL-style attention encoder over the robot
and the humans, and a head that regresses the velocity. Social-NCE acts on the encoder's joint feature h.

Encoder: per-human features of the rotated joint state (mlp1), attention from [e_i, mean e] (softmax
over present humans), attention-weighted interaction features (mlp2), concatenated with the robot's
own (goal) features -> h. Head: h -> (vx, vy) in the goal frame, rotated back to the world frame.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from snce_nav.policies import single
from snce_nav.policies.base import decide_with_crowd
from snce_nav.policies.layers import load_checked_state_dict, mlp
from snce_nav.policies.registry import CHECKPOINT_DIR, register_policy
from snce_nav.policies.sarl import (JOINT_STATE_DIM, SELF_STATE_DIM, from_goal_frame, goal_frame,
                                    rotate_joint_state)
from snce_nav.sim import rules
from snce_nav.sim.config import Kinematics, SimConfig
from snce_nav.sim.crowd_sim import CrowdObservation

SHIPPED = ("bc-vanilla", "bc-random", "bc-snce", "bc-snce-unicycle")  # *-unicycle: a differential-drive robot


class SocialAttentionEncoder(nn.Module):
    """(B, N, 13) rotated joint states + mask (B, N) -> joint feature h (B, feature_dim).

    SARL's structure at a width chosen for speed (the imitation network trains for 200 epochs on
    ~10^5 samples; CrowdNav's value-network widths would cost ~5x the arithmetic per sample):
    e_i = mlp1(s_i) (13-64-64); score_i = w . relu(A e_i + G mean_j e_j) (the [e_i, mean e] layer split
    in two so the mean is transformed once per sample); softmax over present humans; social feature
    = sum_i a_i relu(M e_i) (32); robot goal feature relu(R s_self) (32); h = [social, robot] (64).
    """

    def __init__(self, width: int = 64, social_dim: int = 32, robot_dim: int = 32) -> None:
        super().__init__()
        self.mlp1 = mlp(JOINT_STATE_DIM, [width, width], last_relu=True)
        self.attention_e = nn.Linear(width, width)
        self.attention_g = nn.Linear(width, width, bias=False)
        self.attention_out = nn.Linear(width, 1)
        self.mlp2 = mlp(width, [social_dim], last_relu=True)
        self.robot = mlp(SELF_STATE_DIM, [robot_dim], last_relu=True)
        self.feature_dim = social_dim + robot_dim

    def attention_weights(self, e: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        present = mask.unsqueeze(-1).to(e.dtype)
        mean = (e * present).sum(1) / present.sum(1).clamp(min=1.0)  # (B, width)
        hidden = torch.relu(self.attention_e(e) + self.attention_g(mean).unsqueeze(1))
        scores = self.attention_out(hidden).squeeze(-1)  # (B, N)
        return torch.softmax(scores.masked_fill(~mask, -1e9), dim=1) * mask.to(e.dtype)

    def forward(self, state: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        e = self.mlp1(state)  # (B, N, width)
        weights = self.attention_weights(e, mask)
        social = (weights.unsqueeze(-1) * self.mlp2(e)).sum(1)  # (B, social_dim)
        return torch.cat([social, self.robot(state[:, 0, :SELF_STATE_DIM])], dim=-1)


class AbsoluteStateEncoder(nn.Module):
    """The official Social-NCE code's information structure, for the ablation of docs/snce.md.

    The official imitation network never sees where a human is *relative to the robot*: the robot's
    absolute state and each human's absolute state (with its offsets to the other humans) go through
    separate MLPs and meet only in a joint embedding, before attention pooling. This encoder gives our
    network the same inputs and the same branch layout, so the effect of the representation can be
    measured on our data and protocol. Absolute means the frame centred on the goal, x-axis from the
    robot to the goal (what the rotated joint state allows: the robot is at (-dg, 0), human i at
    (px_i - dg, py_i)); in circle crossing that axis barely turns during an episode.

    robot (-dg, 0, vx, vy) -> 32-32; human i [x_i, y_i, vx_i, vy_i, (s_j - s_i) for j != i] -> 64-64-32;
    pair [robot, human] -> 64; pairwise feature 64-64, attention score 64-1 (softmax over present
    humans); crowd = sum_i a_i feature_i; task (dg, 0, vx, vy) -> 64-64; h = relu(W [task, crowd]) (64).
    """

    def __init__(self, width: int = 64, local_dim: int = 32, max_humans: int = 5) -> None:
        super().__init__()
        self.max_humans = max_humans
        self.robot_branch = mlp(4, [local_dim, local_dim], last_relu=True)
        self.human_branch = mlp(4 * max_humans, [width, width, local_dim], last_relu=True)
        self.pair = mlp(2 * local_dim, [width], last_relu=True)
        self.pairwise = mlp(width, [width, width])
        self.score = mlp(width, [width, 1])
        self.task = mlp(4, [width, width], last_relu=True)
        self.joint = mlp(2 * width, [width], last_relu=True)
        self.feature_dim = width

    def forward(self, state: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        B, N, _ = state.shape
        if N > self.max_humans:
            raise ValueError(f"AbsoluteStateEncoder was built for at most {self.max_humans} humans, got {N}")
        present = mask.to(state.dtype)
        dg, vx, vy = state[:, 0, 0], state[:, 0, 4], state[:, 0, 5]
        zero = torch.zeros_like(dg)
        robot = torch.stack([-dg, zero, vx, vy], dim=-1)  # (B, 4)
        task = torch.stack([dg, zero, vx, vy], dim=-1)  # the goal relative to the robot, and its velocity
        human = torch.stack([state[..., 6] - dg[:, None], state[..., 7], state[..., 8], state[..., 9]], dim=-1)
        human = human * present[..., None]  # (B, N, 4)
        if N < self.max_humans:  # absent slots: zeros, masked below
            human = torch.cat([human, human.new_zeros(B, self.max_humans - N, 4)], dim=1)
            present = torch.cat([present, present.new_zeros(B, self.max_humans - N)], dim=1)
            mask = present > 0
        M = self.max_humans
        offsets = (human[:, None, :, :] - human[:, :, None, :]) * present[:, None, :, None]  # (B, i, j, 4)
        others = ~torch.eye(M, dtype=torch.bool, device=state.device)
        offsets = offsets[:, others].reshape(B, M, (M - 1) * 4)  # j != i, in order
        e_human = self.human_branch(torch.cat([human, offsets], dim=-1))  # (B, M, local)
        e_robot = self.robot_branch(robot)[:, None, :].expand(B, M, -1)
        pair = self.pair(torch.cat([e_robot, e_human], dim=-1))  # (B, M, width)
        scores = self.score(pair).squeeze(-1).masked_fill(~mask, -1e9)
        weights = torch.softmax(scores, dim=1) * present
        crowd = (weights.unsqueeze(-1) * self.pairwise(pair)).sum(1)
        return self.joint(torch.cat([self.task(task), crowd], dim=-1))


WORLD_STATE_DIM = 10  # world joint state row: robot (px, py, vx, vy, gx, gy), human i (px, py, vx, vy)


def world_joint_state(robot_pos: np.ndarray, robot_vel: np.ndarray, robot_goal: np.ndarray,
                      human_pos: np.ndarray, human_vel: np.ndarray) -> np.ndarray:
    """The official imitation network's inputs as one row per human, in the world frame (float32).

    (..., 2) robot arrays and (..., N, 2) human arrays -> (..., N, 10): the robot's state
    [px, py, vx, vy, gx, gy] (``sail.py``'s ``robot_state``) repeated on every row, then human i's
    [px, py, vx, vy] (its ``human_state``).
    """
    robot = np.concatenate([robot_pos, robot_vel, robot_goal], axis=-1)
    N = human_pos.shape[-2]
    robot = np.broadcast_to(robot[..., None, :], robot.shape[:-1] + (N, 6))
    return np.concatenate([robot, human_pos, human_vel], axis=-1).astype(np.float32)


class WorldStateEncoder(nn.Module):
    """The official code's imitation network (``crowd_nav/policy/sail.py``, ``ExtendedNetwork``) up to
    its joint feature, on world-frame inputs (``world_joint_state``).

    robot (px, py, vx, vy) -> 32-32; human i [px, py, vx, vy, (s_j - s_i) for j != i] (its
    ``MultiAgentTransform``) -> 64-64, then 64-32; pair [robot, human] -> 64; pairwise feature 64-64-64,
    attention 64-64-1 (softmax over the humans, absent ones masked); crowd = sum_i a_i feature_i; task
    (g - p, v) -> 64-64; h = relu(W [task, crowd]) (64), the input of the official ``Linear(64, 2)`` planner.
    """

    def __init__(self, width: int = 64, local_dim: int = 32, max_humans: int = 5) -> None:
        super().__init__()
        self.max_humans = max_humans
        self.robot_encoder = mlp(4, [local_dim, local_dim], last_relu=True)
        self.human_encoder = mlp(4 * max_humans, [width, width], last_relu=True)
        self.human_head = mlp(width, [local_dim], last_relu=True)
        self.joint_embedding = mlp(2 * local_dim, [width], last_relu=True)
        self.pairwise = mlp(width, [width, width])
        self.attention = mlp(width, [width, 1])
        self.task_encoder = mlp(4, [width, width], last_relu=True)
        self.joint_encoder = mlp(2 * width, [width], last_relu=True)
        self.feature_dim = width

    def inputs(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The three inputs the network reads from a world-frame joint state: each human with its offsets to
        the others (B, N, 4N), the robot's (px, py, vx, vy) (B, 4) and the task (g - p, v) (B, 4)."""
        B, N, _ = state.shape
        if N != self.max_humans:
            raise ValueError(f"WorldStateEncoder was built for {self.max_humans} humans, got {N}")
        robot = state[:, 0, :6]
        human = state[..., 6:10]  # (B, N, 4)
        offsets = human[:, None, :, :] - human[:, :, None, :]  # (B, i, j, 4): s_j - s_i
        others = ~torch.eye(N, dtype=torch.bool, device=state.device)
        offsets = offsets[:, others].reshape(B, N, (N - 1) * 4)  # j != i, in order
        task = torch.cat([robot[:, 4:6] - robot[:, :2], robot[:, 2:4]], dim=-1)
        return torch.cat([human, offsets], dim=-1), robot[:, :4], task

    def forward(self, state: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        B, N, _ = state.shape
        humans, robot, task_in = self.inputs(state)
        emb_human = self.human_head(self.human_encoder(humans))
        emb_robot = self.robot_encoder(robot)[:, None, :].expand(B, N, -1)
        pair = self.joint_embedding(torch.cat([emb_robot, emb_human], dim=-1))
        scores = self.attention(pair).squeeze(-1).masked_fill(~mask, -1e9)
        crowd = (torch.softmax(scores, dim=1).unsqueeze(-1) * self.pairwise(pair)).sum(1)
        task = self.task_encoder(task_in)
        return self.joint_encoder(torch.cat([task, crowd], dim=-1))


ENCODERS = {"sarl": SocialAttentionEncoder, "absolute": AbsoluteStateEncoder, "world": WorldStateEncoder}
HEADS = ("mlp", "linear")  # mlp: h -> 64 -> 2 (ours); linear: h -> 2 (the official planner)
_UNCLIPPED = "speed_unclipped"  # a buffer whose presence in a state_dict says: deploy without the speed clip


class ImitationNetwork(nn.Module):
    """Encoder + velocity head. forward -> (velocity (B, 2), h (B, feature_dim)).

    ``encoder``: "sarl" (the default, SocialAttentionEncoder), "absolute" (AbsoluteStateEncoder, the
    official code's input structure in the goal frame) or "world" (WorldStateEncoder, the official network
    on world-frame inputs). The velocity is in the goal frame, or in the world frame for "world".
    ``head``: "mlp" (h -> 64 -> 2, the default) or "linear" (one Linear(h, 2), the official planner, so
    that h, the query of Social-NCE, is the last hidden layer). ``clip_speed=False`` deploys the policy
    without clipping its speed to v_pref (the official code's ``ActionXY(action)``); it is recorded in the
    state_dict as a buffer, so the checkpoint says how it is deployed.
    """

    def __init__(self, encoder: str = "sarl", head: str = "mlp", clip_speed: bool = True) -> None:
        super().__init__()
        if encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {sorted(ENCODERS)}, got {encoder!r}")
        if head not in HEADS:
            raise ValueError(f"head must be one of {', '.join(HEADS)}, got {head!r}")
        self.encoder_kind = encoder
        self.head_kind = head
        self.clip_speed = clip_speed
        self.encoder = ENCODERS[encoder]()
        dims = [64, 2] if head == "mlp" else [2]
        self.head = mlp(self.encoder.feature_dim, dims, last_relu=False)
        if not clip_speed:
            self.register_buffer(_UNCLIPPED, torch.ones(()))

    def forward(self, state: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.encoder(state, mask)
        return self.head(h), h


class ImitationPolicy:
    """Batched deployable policy: current observation only (no privileged information).

    The predicted velocity is clipped to the robot's v_pref (its maximum speed), unless the network
    was trained to be deployed without (``ImitationNetwork(clip_speed=False)``).
    """

    privileged = False

    def __init__(self, model: ImitationNetwork, name: str = "bc", kinematics: Kinematics | None = None,
                 frozen: bool = False) -> None:
        self.model = model.eval()
        self.name = name
        self.kinematics = kinematics  # what it was trained for (None: take the configuration's, for "bc")
        self.config: SimConfig | None = None
        # weights that never change (a loaded checkpoint): one observation goes through policies.single
        self.single = single.Weights(model) if frozen and model.encoder_kind == "sarl" else None

    def reset(self, config: SimConfig, batch_size: int) -> None:
        if self.kinematics is not None and config.kinematics is not self.kinematics:
            raise ValueError(f"policy {self.name} was trained for a {self.kinematics.value} robot "
                             f"(kinematics='{self.kinematics.value}')")
        if config.kinematics is Kinematics.UNICYCLE and self.model.encoder_kind == "world":
            raise ValueError(f"policy {self.name}: a unicycle robot needs its heading as an input, which the "
                             "world encoder has not (train it with --encoder sarl)")
        self.config = config

    def act(self, obs: CrowdObservation) -> np.ndarray:
        """World-frame (vx, vy) per episode (B, 2), or the unicycle's (v, rotation) that moves the robot with
        the predicted velocity; finished episodes get (0, 0), an episode with nobody in view the straight
        path to the goal."""
        if self.config is None:
            raise RuntimeError(f"{self.name}: act called before reset(config, batch_size)")
        if (self.single is not None and obs.batch_size == 1 and self.config.kinematics is Kinematics.HOLONOMIC
                and obs.human_mask[0].any()):
            return self._decide_one(obs)
        return decide_with_crowd(obs, self.config, self._decide)

    @torch.inference_mode()
    def _decide_one(self, obs: CrowdObservation) -> np.ndarray:
        """``_decide`` of one observation of a holonomic robot with people in view (policies.single): the same
        operations on one row, so the same action to the bit."""
        if not obs.active[0]:
            return np.zeros((1, 2))
        wx, wy = self._world_velocity_one(obs, unicycle=False)
        if self.model.clip_speed:
            scale = min(1.0, float(obs.robot_v_pref[0]) / max(float(np.hypot(wx, wy)), 1e-12))
            wx, wy = wx * scale, wy * scale
        return np.array([[wx, wy]])

    def _world_velocity_one(self, obs: CrowdObservation, unicycle: bool) -> tuple[float, float]:
        """The network's velocity for episode 0, in the world frame (policies.single; under inference mode)."""
        state, mask, cos, sin = single.observation_inputs(obs, unicycle)
        vx, vy = single.imitation_velocity(self.single, self.model.head_kind, state, mask)[0].tolist()
        return single.from_goal_frame(vx, vy, cos, sin)

    @torch.inference_mode()
    def _decide(self, obs: CrowdObservation) -> np.ndarray:
        unicycle = self.config.kinematics is Kinematics.UNICYCLE
        if self.single is not None and obs.batch_size == 1:
            world = np.array([self._world_velocity_one(obs, unicycle)])
        elif self.model.encoder_kind == "world":
            state = world_joint_state(obs.robot_pos, obs.robot_vel, obs.robot_goal, obs.human_pos, obs.human_vel)
            v, _ = self.model(torch.as_tensor(state), torch.as_tensor(obs.human_mask))
            world = v.numpy().astype(np.float64)
        else:
            state = rotate_joint_state(obs.robot_pos, obs.robot_vel, obs.robot_goal, obs.robot_radius,
                                       obs.robot_v_pref, obs.human_pos, obs.human_vel, obs.human_radius,
                                       obs.human_mask, robot_theta=obs.robot_theta if unicycle else None)
            v, _ = self.model(torch.as_tensor(state), torch.as_tensor(obs.human_mask))
            world = from_goal_frame(v.numpy().astype(np.float64), *goal_frame(obs.robot_pos, obs.robot_goal))
        if self.model.clip_speed:
            speed = np.hypot(world[:, 0], world[:, 1])
            world = world * np.minimum(1.0, obs.robot_v_pref / np.maximum(speed, 1e-12))[:, None]
        if unicycle:
            world = rules.unicycle_command(world, obs.robot_theta, self.config.rotation_limit)
        return np.where(obs.active[:, None], world, 0.0)


class ImitationCheckpointError(ValueError):
    """A checkpoint that is not an ImitationNetwork state_dict (names the file and the problem)."""


def encoder_of(state: dict) -> str:
    """Which encoder a train-bc state_dict was made with (its parameter names tell)."""
    if any(str(k).startswith("encoder.human_branch.") for k in state):
        return "absolute"
    return "world" if any(str(k).startswith("encoder.task_encoder.") for k in state) else "sarl"


def network_of(state: dict) -> ImitationNetwork:
    """The (untrained) ImitationNetwork a train-bc state_dict fits: encoder, head and deployment from its keys."""
    head = "mlp" if "head.2.weight" in state else "linear"
    return ImitationNetwork(encoder_of(state), head, clip_speed=_UNCLIPPED not in state)


def load_imitation_network(path: Path | str) -> ImitationNetwork:
    return load_checked_state_dict(path, network_of, ImitationCheckpointError, "an imitation-policy")


def load_imitation_policy(checkpoint: Path | str | None, name: str) -> ImitationPolicy:
    if checkpoint is None and name not in SHIPPED:
        raise ImitationCheckpointError(f"policy '{name}' needs --checkpoint PATH (an epoch_*.pt of snce-nav train-bc)")
    path = Path(checkpoint) if checkpoint is not None else CHECKPOINT_DIR / f"{name}.pt"
    kinematics = None if name == "bc" else (Kinematics.UNICYCLE if name.endswith("-unicycle") else Kinematics.HOLONOMIC)
    return ImitationPolicy(load_imitation_network(path), name=name, kinematics=kinematics, frozen=True)


# "bc" takes any imitation checkpoint (--checkpoint); the shipped names only once their state_dict exists.
register_policy("bc", lambda checkpoint: load_imitation_policy(checkpoint, "bc"))
for _name in SHIPPED:
    if (CHECKPOINT_DIR / f"{_name}.pt").is_file():
        register_policy(_name, lambda checkpoint, _n=_name: load_imitation_policy(checkpoint, _n))
