"""Reinforcement learning for crowd navigation: Rainbow DQN with an optional Social-NCE auxiliary task, and
the SARL expert's value-based RL.

rainbow.py: the C51 target and the update of the network (snce_nav/policies/rainbow_net.py); buffer.py: the
ring buffer of named tensors that SARL's memory and Rainbow's replay build on; replay.py: prioritized n-step
replay that keeps each transition's futures; run.py: a Rainbow run's settings, state, checkpoint and the
steps online and offline training share; train.py: `snce-nav train-rainbow` on the batched simulator;
offline.py: `snce-nav train-rainbow-offline` from bags; minari_export.py: `snce-nav export-minari`;
sarl.py: `snce-nav train-sarl`. The experiments that run them (`snce-nav reproduce rl-online`, `rl-offline`)
are snce_nav.studies'. docs/rainbow.md states every design decision of Rainbow, docs/sarl.md SARL's.
"""
