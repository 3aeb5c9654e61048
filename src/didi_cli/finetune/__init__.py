"""Downstream tasks and fine-tuning of the skill vector z (or of a whole policy)."""
