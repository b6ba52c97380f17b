"""The studies: the experiments of ``snce-nav reproduce`` (imitation and RL), their reports and the results
index, and ``snce-nav eval-checkpoints``. They sit above the job runners they start.
"""
