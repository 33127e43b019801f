"""Fault-tolerant policies: Fourier-basis policies and the fault-recovery policy search (chapter §4)."""
