"""Evaluation: offline metrics on generated segments, closed-loop rollouts, exports."""
