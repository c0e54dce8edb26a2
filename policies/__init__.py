"""What decides: learners, replay and sample selection, SIMIL, the optimum, evaluation.

Builds on ``simulator``; never imports ``app``. The learners arrive with later issues.
"""
