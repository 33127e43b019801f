"""vjax.sim.fused on the panel world in float32 (the GPU's dtype): the fused step stays as near the MJX world's
float32 step as MJX's own rounding. A regression test: before the solver stopped at MuJoCo's tolerance, float32
rounding in its gradient kept moving the light arm joints after convergence (1e-2 rad/s after 50 steps of the
benchmark's pressed worlds, against MJX float32's 9e-6 from float64; docs/benchmarks.md, twenty-fourth session)."""

import jax
import numpy as np

from benchmarks import mjx as bench_mjx
from vjax.sim.fused import FusedArmWorld

N, STEPS = 16, 50


def test_float32_panel_step_follows_the_mjx_world():
    assert not jax.config.jax_enable_x64
    world = bench_mjx.make_world("vehicle+arm+panel", 0.002)
    d, thrust, params, action = bench_mjx.world_inputs(world, N, seed=N)  # every end-effector pressed on a handle
    ref, _ = bench_mjx.hydro_runner(world, STEPS)(d, thrust, params, action)
    qpos, qvel, _ = FusedArmWorld(world).rollout(d.qpos, d.qvel, thrust, action, params.health, STEPS)
    assert np.asarray(qvel).dtype == np.float32
    np.testing.assert_allclose(np.asarray(qvel), np.asarray(ref.qvel), rtol=0, atol=2e-4)  # |qvel| up to 0.03
    np.testing.assert_allclose(np.asarray(qpos), np.asarray(ref.qpos), rtol=0, atol=1e-5)
