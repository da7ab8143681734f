"""Analyses of the closed loop: its linear sampled-data model and the stability verdict
judged from a run's dynamics (SPEC §8; docs/loop_stability.md)."""
