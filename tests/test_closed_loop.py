"""vjax.closed_loop: the DMP reproduction driven by a decision on perceived inputs (float64)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vjax import closed_loop as cl
from vjax.dmp import RolloutConfig, initial_state, rollout
from vjax.dmp.model import equilibrium
from vjax.fuzzy import RFDM2_RULES, RFDM3_RULES, from_vector, rfdm2_untuned, rfdm3_untuned, to_vector

pytestmark = pytest.mark.usefixtures("x64")

# a calm world: no oscillation, every sample received at once, no noise, no force events
CALM = cl.WorldConfig(duration_s=30.0, episodes_per_minute=0.0, drop_probability=0.0, dropouts_per_minute=0.0,
                      latency_range_s=(0.0, 0.0), sensor_noise_m=0.0, force_events_per_minute=0.0)
START = np.array([-0.6, 0.05, -0.05])


@pytest.fixture(scope="module")
def model(x64):
    return cl.reaching_skill()


def calm_world(config=CALM):
    return cl.scripted_world(config, [], START)


def test_plus_one_advances_minus_one_retracts_along_the_path(model):
    n, forward = CALM.num_steps, 100  # 5 s forward (about half the approach), then backward
    decisions = np.concatenate([np.ones(forward), -np.ones(n - forward)])
    run = cl.run_in_world(calm_world(), model, cl.SequencePolicy(jnp.asarray(decisions)), CALM)
    phase = np.asarray(run.trajectory.phase)
    distance = np.asarray(run.distance_m)
    assert np.all(np.diff(phase[:forward]) < 0) and np.all(np.diff(phase[forward:]) >= 0)
    assert distance[forward] < 0.6 * distance[0]  # it went a good part of the way
    assert distance[-1] > 0.9 * distance[0]  # and came back
    # the same decisions through the open-loop DMP rollout (an independent integration of eq. 8 with the
    # phase s' = -alpha r s): the closed loop applies each decision for dmp_substeps steps
    sub = CALM.dmp_substeps
    reference = rollout(model, initial_state(model, jnp.asarray(START)),
                        RolloutConfig(num_steps=n * sub, dt=CALM.dt_s / sub), decision=jnp.repeat(decisions, sub))
    np.testing.assert_allclose(run.trajectory.position, reference.position[sub - 1::sub], atol=1e-12)
    np.testing.assert_allclose(phase, reference.phase[sub - 1::sub], rtol=1e-12)
    # retracting follows the learned path back (chapter §3.5): after the turn (the arm's momentum carries
    # it a few cm on for about 1.5 s) and away from the start (which is not on the learned path), the way
    # back stays within 1 cm of the way there, and it ends at the first attractor
    forward_path = np.asarray(run.end_effector_m[:forward])
    back = np.asarray(run.end_effector_m[forward:])
    gap = np.min(np.linalg.norm(back[:, None, :] - forward_path[None, :, :], axis=-1), axis=1)
    middle = (np.arange(n - forward) >= 35) & (phase[forward - 1:-1] < phase[40])
    assert middle.sum() > 15 and gap[middle].max() < 0.01
    assert gap[:35].max() < 0.06
    assert np.linalg.norm(back[-1] - np.asarray(equilibrium(model, 0.0))) < 0.02
    assert not np.any(run.reached)


def test_no_rfdm_is_decision_one_and_reaches_a_calm_valve(model):
    world = calm_world()
    none = cl.run_in_world(world, model, None, CALM)
    one = cl.run_in_world(world, model, cl.ConstantPolicy(1.0), CALM)
    np.testing.assert_array_equal(none.end_effector_m, one.end_effector_m)
    metrics = cl.loop_metrics(none, CALM)
    assert bool(metrics.reached) and not bool(metrics.collided)
    # the phase ends at t_final = model.duration at full speed; the arm is within tolerance shortly after
    assert float(model.duration) <= float(metrics.time_to_reach_s) < float(model.duration) + 2.0
    after = int(np.argmax(np.asarray(none.reached)))
    assert np.all(np.asarray(none.mode[after:]) == cl.HOLD)
    np.testing.assert_array_equal(none.decision[after:], 0.0)


def test_rfdm_reverses_on_a_big_oscillation_and_resumes(model):
    config = CALM
    world = cl.scripted_world(config, [(4.0, 6.0, 0.12, 1.0, 1)], START)
    run = cl.run_in_world(world, model, rfdm2_untuned(), config)
    decision, phase = np.asarray(run.decision), np.asarray(run.trajectory.phase)
    first = int(np.argmax(decision < 0))
    assert decision[first] < 0 and run.time_s[first] > 4.0
    assert phase[first:].max() > phase[first] + 0.05  # went back along the path
    assert bool(cl.loop_metrics(run, config).reached)  # and resumed to the valve once it calmed down


def test_same_key_same_world_whatever_the_policy_and_vmap(model):
    config = cl.WorldConfig(duration_s=6.0)
    keys = jax.random.split(jax.random.key(3), 2)
    rfdm = cl.closed_loop(keys[1], model, rfdm2_untuned(), config)
    none = cl.closed_loop(keys[0], model, None, config)
    worlds = cl.sample_worlds(keys, config)
    np.testing.assert_array_equal(worlds.valve_position_m[1], rfdm.valve_position_m)
    runs = cl.run_in_worlds(worlds, model, None, config, jax.vmap(cl.policy_key)(keys))
    np.testing.assert_array_equal(runs.valve_position_m[1], rfdm.valve_position_m)
    np.testing.assert_allclose(runs.inputs[1], rfdm.inputs, rtol=1e-12)  # RFDM-2's inputs do not depend on the arm
    np.testing.assert_allclose(runs.end_effector_m[0], none.end_effector_m, rtol=1e-12)  # vmapped = one by one
    assert not np.allclose(runs.end_effector_m[1], rfdm.end_effector_m)
    vmapped = jax.vmap(lambda k: cl.closed_loop(k, model, None, config))(keys)  # vmappable over keys
    np.testing.assert_allclose(vmapped.end_effector_m, runs.end_effector_m, rtol=1e-12)
    metrics = cl.batch_metrics(keys, model, None, config)
    one = cl.loop_metrics(none, config)
    for field in ("collision_time_s", "min_moving_clearance_m", "time_to_reach_s"):
        np.testing.assert_allclose(getattr(metrics, field)[0], getattr(one, field), rtol=1e-12)


def test_switch_policy_runs_the_member_it_names(model):
    world = cl.scripted_world(CALM, [(4.0, 6.0, 0.12, 1.0, 1)], START)
    members = (cl.ConstantPolicy(1.0), cl.RFDMPolicy(rfdm2_untuned(), RFDM2_RULES), cl.ConstantPolicy(0.5))
    for i, member in enumerate(members):
        switched = cl.run_in_world(world, model, cl.SwitchPolicy(members, jnp.asarray(i)), CALM)
        alone = cl.run_in_world(world, model, member, CALM)
        np.testing.assert_allclose(switched.end_effector_m, alone.end_effector_m, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(switched.policy_decision, alone.policy_decision)


def test_collision_and_reach_follow_their_definitions(model):
    config = CALM
    world = cl.scripted_world(config, [(9.0, 6.0, 0.1, 1.5, 0)], START)  # oscillates when the arm arrives
    run = cl.run_in_world(world, model, None, config)
    distance = np.linalg.norm(np.asarray(run.end_effector_m) - np.asarray(world.valve_position_m), axis=-1)
    speed = np.linalg.norm(np.asarray(world.valve_velocity_mps), axis=-1)
    approach = np.asarray(run.mode) == cl.APPROACH
    expected = approach & (distance < config.contact_radius_m) & (speed > config.moving_speed_mps)
    np.testing.assert_array_equal(run.collision, expected)
    assert expected.any()
    metrics = cl.loop_metrics(run, config)
    assert float(metrics.collision_time_s) == pytest.approx(expected.sum() * config.dt_s)
    first = int(np.argmax(np.asarray(run.reached)))
    assert distance[first] <= config.reach_tolerance_m and speed[first] <= config.moving_speed_mps
    # the valve velocity is the time derivative of its position (central differences, h = 1e-6 s)
    episodes = cl.Episodes(*(jnp.array([v]) for v in (9.0, 6.0, 0.1, 1.5)), jnp.array([0]))
    t, h = np.asarray(world.time_s), 1e-6
    fd = (cl.valve_displacement(jnp.asarray(t + h), episodes)[0] - cl.valve_displacement(jnp.asarray(t - h), episodes)[0]) / (2 * h)
    inside = (t > 9.0 + 1e-3) & (t < 15.0 - 1e-3)
    np.testing.assert_allclose(world.valve_velocity_mps[inside], fd[inside], rtol=1e-6, atol=1e-9)


def test_repeat_mode_approaches_holds_retracts_and_approaches_again(model):
    config = dataclasses.replace(CALM, duration_s=40.0, repeat=True, hold_s=1.0)
    run = cl.run_in_world(cl.scripted_world(config, [], START), model, None, config)
    mode = np.asarray(run.mode)
    changes = mode[np.flatnonzero(np.diff(mode)) + 1]
    np.testing.assert_array_equal(changes[:3], [cl.HOLD, cl.RETRACT, cl.APPROACH])
    assert int(cl.loop_metrics(run, config).reaches) >= 2
    np.testing.assert_array_equal(run.decision[mode == cl.RETRACT], -1.0)


@pytest.mark.parametrize("num_inputs", [2, 3])
def test_the_rfdm_driven_loop_is_differentiable(model, num_inputs):
    config = dataclasses.replace(CALM, duration_s=2.5, num_inputs=num_inputs)
    world = cl.scripted_world(config, [(0.0, 4.0, 0.04, 1.0, 1)], START)
    rules = RFDM2_RULES if num_inputs == 2 else RFDM3_RULES
    theta = to_vector(rfdm2_untuned() if num_inputs == 2 else rfdm3_untuned())

    def loss(theta):
        run = cl.closed_loop_in_world(world, model, cl.RFDMPolicy(from_vector(theta, rules), rules), config,
                                      jax.random.key(0))
        return jnp.sum(run.trajectory.position[:, 0]) + jnp.sum(run.inputs[:, 0] ** 2)

    run = cl.closed_loop_in_world(world, model, cl.RFDMPolicy(from_vector(theta, rules), rules), config,
                                  jax.random.key(0))
    assert np.all(np.asarray(run.decision) > 0)  # away from the phase clamps and the mode switches
    grad = jax.jit(jax.grad(loss))(theta)
    loss = jax.jit(loss)
    eps = 1e-6
    for i in range(theta.shape[0]):
        step = jnp.zeros_like(theta).at[i].set(eps)
        fd = (loss(theta + step) - loss(theta - step)) / (2 * eps)
        np.testing.assert_allclose(grad[i], fd, rtol=1e-5, atol=1e-7)
    assert np.abs(np.asarray(grad)).max() > 1e-3


def test_arguments_are_checked(model):
    with pytest.raises(TypeError, match="config"):
        cl.closed_loop(jax.random.key(0), model, None, config="fast")
    with pytest.raises(TypeError, match="policy"):
        cl.closed_loop(jax.random.key(0), model, "rfdm", CALM)
    with pytest.raises(ValueError, match="inputs"):
        cl.closed_loop(jax.random.key(0), model, rfdm3_untuned(), CALM)
    with pytest.raises(ValueError, match="num_inputs"):
        cl.WorldConfig(num_inputs=4)
    with pytest.raises(ValueError, match="moving_speed_mps"):
        cl.WorldConfig(moving_speed_mps=0.0)
    with pytest.raises(ValueError, match="world.time_s"):
        cl.run_in_world(calm_world(dataclasses.replace(CALM, duration_s=8.0)), model, None, CALM)
    with pytest.raises(ValueError, match="episodes"):
        cl.scripted_world(CALM, [(1.0, -2.0, 0.1, 1.0, 0)])
    for bad in ((1.0, float("nan"), 0.1, 1.0, 0), (1.0, 2.0, float("nan"), 1.0, 0), (1.0, 2.0, 0.1, -1.0, 0)):
        with pytest.raises(ValueError, match="episodes"):
            cl.scripted_world(CALM, [bad])


def test_the_world_force_model_reads_its_config():
    config = dataclasses.replace(CALM, contact_force_n=10.0, contact_still_factor=1.0, contact_oscillation_gain=0.0,
                                 contact_torque_arm_m=0.5)
    force, torque = cl.contact_wrench(0.5 * config.contact_range_m, 0.05, 3.0, config)
    # half contact: 10 N x 0.5 x 1 = 5 N along x plus the 3 N event; torque 0.5 m x 5 N about z
    np.testing.assert_allclose(force, [8.0, 0.0, 0.0], rtol=1e-12)
    np.testing.assert_allclose(torque, [0.0, 0.0, 2.5], rtol=1e-12)
    gained = dataclasses.replace(config, contact_oscillation_gain=2.0)  # factor 1 + 2 x 0.05 / 0.1 = 2
    np.testing.assert_allclose(cl.contact_wrench(0.0, 0.05, 0.0, gained)[0], [20.0, 0.0, 0.0], rtol=1e-12)
    # collision pulses: start u 0.5 of 8 s = 4 s; the height and width are the ends of their ranges at u = 0, 1
    events = dataclasses.replace(CALM, duration_s=8.0, force_events_per_minute=7.5, force_event_width_range_s=(1.5, 3.0))
    t = jnp.array([4.0, 5.0])
    for u in (0.0, 1.0):
        pulse = cl._event_force((jnp.array([0.5]), jnp.array([u]), jnp.array([u])), t, events)
        height = events.force_event_range_n[int(u)]
        width = events.force_event_width_range_s[int(u)]
        np.testing.assert_allclose(pulse, [height, height * np.exp(-1.0 / width**2)], rtol=1e-12)
    with pytest.raises(ValueError, match="force_event_width_range_s"):
        cl.WorldConfig(force_event_width_range_s=(0.0, 1.0))
    with pytest.raises(ValueError, match="contact_force_n"):
        cl.WorldConfig(contact_force_n=-1.0)
