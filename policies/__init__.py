"""What decides: the LSTM-DQN network, the offline learners (DQN, Double DQN, REM,
discrete BCQ), replay over a fixed data set (uniform, PER), rollouts through the
environment and the training job.

This package builds on ``simulator`` and never imports ``app``.
"""
