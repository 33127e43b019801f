"""vjax.sim.render: an episode of the I-AUV world rendered to RGB frames with MuJoCo's offscreen renderer,
and a clear RenderUnavailable where no OpenGL exists. MuJoCo C only (no MJX compile). The frames are
rendered in this process when it has a GL context, else in a child process with MUJOCO_GL=egl (MuJoCo
reads MUJOCO_GL when it is first imported); the test skips with the renderer's message if neither works."""

import json
import os
import subprocess
import sys
import textwrap

import mujoco
import numpy as np
import pytest

from vjax.sim import mjcf, render

HEIGHT, WIDTH = 48, 64

TESTS = os.path.dirname(os.path.abspath(__file__))
RENDER_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    sys.path.insert(0, sys.argv[2])
    import test_sim_render as t
    reason = t.render.unavailable_reason()
    if reason is None:
        tracking, in_hand = t.frames(t.mjcf, t.render)
        np.savez(sys.argv[1], tracking=tracking, in_hand=in_hand)
    print(json.dumps({"reason": reason}))
""")


def poses(model: mujoco.MjModel) -> np.ndarray:
    """Four poses ``(4, nq)``: the start (arm folded), the same again, the vehicle 0.5 m forward, and the
    vehicle yawed by 0.8 rad."""
    q = np.tile(model.qpos0, (4, 1))
    for name, angle in zip(mjcf.JOINT_NAMES, mjcf.WorldConfig().folded_arm):
        q[:, model.jnt_qposadr[model.joint(name).id]] = angle
    q[2, 0] += 0.5
    q[3, 3:7] = [np.cos(0.4), 0.0, 0.0, np.sin(0.4)]
    return q


def frames(mjcf_module, render_module):
    model = mujoco.MjModel.from_xml_string(mjcf_module.build_mjcf())
    q = poses(model)
    return (render_module.render_episode(model, q, height=HEIGHT, width=WIDTH),
            render_module.render_episode(model, q[:1], height=HEIGHT, width=WIDTH, camera="in_hand"))


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    reason = render.unavailable_reason()
    if reason is None:
        return frames(mjcf, render)
    # No GL in this process: a child with MUJOCO_GL=egl renders the same frames (this module imported there).
    out = tmp_path_factory.mktemp("render") / "frames.npz"
    child = subprocess.run([sys.executable, "-c", RENDER_SCRIPT, str(out), TESTS], env=dict(os.environ, MUJOCO_GL="egl"),
                           capture_output=True, text=True, timeout=300, cwd=os.path.dirname(TESTS))
    lines = [line for line in child.stdout.splitlines() if line.startswith("{")]
    if child.returncode != 0 or not lines:
        pytest.skip(f"{reason} (a child with MUJOCO_GL=egl failed too: {child.stderr.strip()[-300:]})")
    child_reason = json.loads(lines[-1])["reason"]
    if child_reason is not None:
        pytest.skip(f"{reason} (with MUJOCO_GL=egl: {child_reason})")
    loaded = np.load(out)
    return loaded["tracking"], loaded["in_hand"]


def test_render_episode_gives_one_rgb_frame_per_pose(rendered):
    tracking, in_hand = rendered
    assert tracking.shape == (4, HEIGHT, WIDTH, 3) and tracking.dtype == np.uint8
    assert in_hand.shape == (1, HEIGHT, WIDTH, 3)
    assert all(frame.std() > 5.0 for frame in tracking)  # a scene, not a blank buffer
    np.testing.assert_array_equal(tracking[0], tracking[1])  # the same pose draws the same frame
    # The tracking camera follows the vehicle: a forward move shifts the seabed behind it, a yaw turns
    # the vehicle in the frame; both change the picture.
    assert np.abs(tracking[2].astype(int) - tracking[0]).mean() > 0.5
    assert np.abs(tracking[3].astype(int) - tracking[0]).mean() > 0.5
    # The hull (rgba 0.9 0.6 0.1, orange) fills the middle of the tracking view: red well above blue there.
    middle = tracking[0, HEIGHT // 3:2 * HEIGHT // 3, WIDTH // 3:2 * WIDTH // 3].reshape(-1, 3).astype(float)
    assert middle[:, 0].mean() > middle[:, 2].mean() + 40.0
    assert np.abs(in_hand[0].astype(int) - tracking[0]).mean() > 5.0  # another camera, another view


def test_bad_render_inputs_raise_value_errors():
    model = mujoco.MjModel.from_xml_string(mjcf.build_mjcf(config=mjcf.WorldConfig(arm="none", panel=False)))
    q = np.tile(model.qpos0, (2, 1))
    with pytest.raises(ValueError, match="qpos"):
        render.render_episode(model, q[:, :3])
    with pytest.raises(ValueError, match="qpos"):
        render.render_episode(model, np.where(np.arange(model.nq) == 0, np.nan, q))
    with pytest.raises(ValueError, match="offscreen buffer"):
        render.render_episode(model, q, height=2000, width=64)
    with pytest.raises(ValueError, match="camera"):
        render.render_episode(model, q, camera="no_such_camera")
    with pytest.raises(TypeError, match="model"):
        render.render_episode("world.xml", q)


def test_no_gl_raises_a_clear_error():
    """With a backend that cannot start here (GLFW without a display), RenderUnavailable names MUJOCO_GL."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glfw"
    script = textwrap.dedent("""
        import mujoco, numpy as np
        from vjax.sim import render
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><light pos='0 0 1'/></worldbody></mujoco>")
        try:
            render.render_episode(model, np.zeros((1, 0)))
            print("RENDERED")
        except render.RenderUnavailable as error:
            print("UNAVAILABLE", error, "|", render.unavailable_reason() == str(error))
    """)
    child = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120,
                           cwd=os.path.dirname(TESTS))
    assert child.returncode == 0, child.stderr[-2000:]
    if "RENDERED" in child.stdout:
        pytest.skip("GLFW made a context without a display here: nothing to check")
    assert "UNAVAILABLE" in child.stdout and "MUJOCO_GL" in child.stdout and "egl" in child.stdout
    assert child.stdout.strip().endswith("| True")
