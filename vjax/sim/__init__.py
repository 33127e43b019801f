"""The MJX I-AUV world: Girona 500 + ECA 5E Micro arm + PANDORA valve panel, Fossen hydrodynamics in
the MJX step (:mod:`vjax.sim.hydro`), MJCF generated from vjax.auv's parameters (:mod:`vjax.sim.mjcf`),
a mujoco_playground-like interface (:mod:`vjax.sim.env`), NED <-> MuJoCo frames in :mod:`vjax.sim.frames`; the chapter's fault-recovery episode in the world
(:mod:`vjax.sim.recovery`)."""

from vjax.sim.env import State, World, make_params_batch
from vjax.sim.hydro import WorldParams
from vjax.sim.mjcf import WorldConfig, build_mjcf
from vjax.sim.recovery import (mjx_recovery_episode, mjx_recovery_episodes, mjx_recovery_objective,
                               mjx_recovery_rollout, recovery_params, recovery_world)

__all__ = ["State", "World", "WorldConfig", "WorldParams", "build_mjcf", "make_params_batch", "mjx_recovery_episode",
           "mjx_recovery_episodes", "mjx_recovery_objective", "mjx_recovery_rollout", "recovery_params",
           "recovery_world"]
