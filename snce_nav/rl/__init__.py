"""Reinforcement learning for crowd navigation: Rainbow DQN with an optional Social-NCE auxiliary task.

rainbow.py: the network and the loss (one learner module); replay.py: prioritized n-step replay that keeps
each transition's futures; train.py: `snce-nav train-rainbow` on the batched simulator; offline.py:
`snce-nav train-rainbow-offline` from bags; study.py: `snce-nav reproduce rl-online` and `rl-offline`;
minari_export.py: `snce-nav export-minari`. docs/rainbow.md states every design decision.
"""
