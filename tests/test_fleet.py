"""The expanded structure-of-arrays fleet step equals the matrix form of the Fossen model, in still
water and in an ocean current (more current checks: tests/test_physics.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax.auv import integrators
from vjax.auv.fleet import simulate_fleet
from vjax.auv.params import cola2_params, geometric_added_mass_params

pytestmark = pytest.mark.usefixtures("x64")


@pytest.mark.parametrize("make", [cola2_params, geometric_added_mass_params])
@pytest.mark.parametrize("current", [None, (0.4, -0.42, 0.1)], ids=["still", "current"])
def test_fleet_matches_matrix_form(make, current):
    params = make(jnp.float64).replace(cog_m=jnp.array([0.01, -0.02, 0.03]))
    n, steps, dt = 7, 40, 0.05
    key = jax.random.key(0)
    nu = 0.3 * jax.random.normal(key, (n, 6), jnp.float64)
    eta = 0.2 * jax.random.normal(jax.random.key(1), (n, 6), jnp.float64)
    command = 80 * jax.random.uniform(jax.random.key(2), (n, 5), jnp.float64, -1.5, 1.5)
    health = jax.random.uniform(jax.random.key(3), (n, 5), jnp.float64)
    config = integrators.SimulationConfig(dt=dt, num_steps=steps)

    def reference(e, v, c, h):
        state = integrators.VehicleState(eta=e, nu=v, thrust=jnp.zeros(5, jnp.float64))
        states, _ = integrators.simulate(params, state, integrators.constant_command(c), None, h, config,
                                         current_ned=None if current is None else jnp.asarray(current))
        return states.eta[-1], states.nu[-1], states.thrust[-1]

    expected = jax.vmap(reference)(eta, nu, command, health)
    got = simulate_fleet(params, eta.T, nu.T, jnp.zeros((5, n), jnp.float64), command.T, health.T, dt, steps,
                         current_ned=current)
    for a, b in zip(got, expected):
        np.testing.assert_allclose(np.asarray(a).T, b, rtol=1e-10, atol=1e-10)
