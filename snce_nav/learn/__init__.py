"""Learners, one file per algorithm (CleanRL style): a dataclass of arguments and a visible training loop.

- ``sarl_rl``: the SARL expert (imitation warm start on ORCA, then CrowdNav's value-based RL).
- ``replay``: the replay buffer shared by the off-policy learners.
"""
