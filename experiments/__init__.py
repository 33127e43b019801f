"""Experiment scripts: one per paper result or sweep. ``python -m experiments.reproduce --quick`` runs all."""
