"""Fault-tolerant policies: Fourier-basis policies and the fault-recovery policy search (chapter §4).

The recovery episode is written once (:mod:`vjax.policy.episode`) and run by three engines
(:mod:`vjax.policy.recovery_fleet`); :mod:`vjax.policy.fault_recovery` is its public face and
:mod:`vjax.policy.task` holds the task and result types."""

from vjax.policy.task import EpisodeResult, RecoveryTask

__all__ = ["EpisodeResult", "RecoveryTask"]
