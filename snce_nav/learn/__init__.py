"""Learners, one file per algorithm (CleanRL style): a dataclass of arguments and a visible training loop.

- ``bc``: imitation of demonstrations with the Social-NCE task; ``bc_net``: its network's forward and
  backward written out by hand (training speed only).

SARL's value-based RL and the replay buffer it shares with Rainbow are reinforcement learning: snce_nav.rl.
"""
