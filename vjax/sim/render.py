"""Rendering an episode of the MJX I-AUV world to RGB frames (MuJoCo's offscreen renderer).

An episode is a sequence of MuJoCo ``qpos`` (``(T, nq)``, e.g. ``World.rollout``'s ``trajectory["qpos"]``);
each is set on a MuJoCo C ``MjData`` of the world's model (``World.mj_model``, the MJCF of
:mod:`vjax.sim.mjcf`), forwarded, and drawn by ``mujoco.Renderer`` from a camera that tracks the vehicle
(or a camera of the model: ``"in_hand"``, the end-effector camera). The library returns arrays and never
writes files; experiments write PNG frames / MP4 (experiments/mjx_world.py ``--render``).

OpenGL: MuJoCo picks its GL backend from the environment variable ``MUJOCO_GL`` when Python first
imports ``mujoco`` (mujoco/rendering/classic/gl_context.py): ``egl`` on a headless GPU machine (or with
Mesa's EGL on a CPU), ``osmesa`` for pure software rendering, unset or ``glfw`` with a display. Set it
before anything imports mujoco (``MUJOCO_GL=egl python -m experiments.mjx_world --render``). Where no GL
context can be made, :func:`render_episode` raises :class:`RenderUnavailable` saying so, and
:func:`unavailable_reason` returns the same message (tests skip with it).

Viewing the world interactively (a display needed):

    python -m vjax.sim --out world.xml            # [--arm none|locked|actuated] [--no-panel]
    python -m mujoco.viewer --mjcf=world.xml

MuJoCo's viewer runs its own C physics on that file: the stock physics without vjax.sim.hydro's
hydrodynamics (no buoyancy, added mass or damping: the vehicle sinks under gravity), good for looking
at the geometry, the thruster sites, the arm's joints and the panel.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from vjax import validation


class RenderUnavailable(RuntimeError):
    """No OpenGL context could be made for MuJoCo's offscreen renderer (the message says why and what to set)."""


def _hint(error: BaseException) -> str:
    gl = os.environ.get("MUJOCO_GL")
    return (f"MuJoCo's offscreen renderer has no OpenGL context (MUJOCO_GL={gl!r}; "
            f"{type(error).__name__}: {str(error).strip().splitlines()[0] if str(error).strip() else ''}). "
            "Set MUJOCO_GL=egl (headless GPU, or Mesa's EGL) or MUJOCO_GL=osmesa (software) before Python "
            "imports mujoco, or run with a display.")


_GL_FAILURE: list = []  # the message of this process's failed GL start, if any


def _renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """``mujoco.Renderer``, or :class:`RenderUnavailable`. A GL start is tried once per process: after a
    failed one (GLFW without a display, say) MuJoCo 4.0.1 aborts the whole process on a second try
    (libc++abi "recursive initialization" in mjr_makeContext), so the first failure is remembered."""
    if _GL_FAILURE:
        raise RenderUnavailable(_GL_FAILURE[0])
    try:
        return mujoco.Renderer(model, height, width)
    except ValueError:
        raise  # a frame larger than the model's offscreen buffer: the caller's error, not GL's
    except Exception as error:  # noqa: BLE001 (GLFW, EGL, OSMesa and PyOpenGL raise different classes)
        _GL_FAILURE.append(_hint(error))
        raise RenderUnavailable(_GL_FAILURE[0]) from error


def unavailable_reason() -> str | None:
    """None if an offscreen GL context can be made in this process, else the message
    :class:`RenderUnavailable` would carry (tries a 16 x 16 render of an empty model, once: a failure is
    remembered for the life of the process)."""
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><light pos='0 0 1'/></worldbody></mujoco>")
    try:
        with _renderer(model, 16, 16) as renderer:
            data = mujoco.MjData(model)
            mujoco.mj_forward(model, data)
            renderer.update_scene(data)
            renderer.render()
    except RenderUnavailable as error:
        return str(error)
    return None


def tracking_camera(model: mujoco.MjModel, body: str = "vehicle", distance: float = 3.5, azimuth: float = 135.0,
                    elevation: float = -20.0) -> mujoco.MjvCamera:
    """A free camera that follows ``body`` from ``distance`` [m] at ``azimuth`` / ``elevation`` [deg]."""
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    camera.trackbodyid = model.body(body).id
    camera.distance, camera.azimuth, camera.elevation = distance, azimuth, elevation
    return camera


def render_episode(model: mujoco.MjModel, qpos, *, height: int = 240, width: int = 320, camera=None) -> np.ndarray:
    """RGB frames ``(T, height, width, 3)`` uint8 of the poses ``qpos (T, model.nq)``.

    Args:
      model: the world's MuJoCo model (``World.mj_model``).
      qpos: ``(T, nq)`` finite joint positions (NumPy or JAX), one frame each (take every k-th step for a
        frame rate); velocities are not needed (each frame is ``mj_forward`` at rest).
      height, width: pixels, at most the model's offscreen buffer (480 x 640 for the vjax.sim MJCF).
      camera: None (a camera tracking the vehicle, :func:`tracking_camera`), a camera name of the model
        (``"in_hand"``) or an ``mujoco.MjvCamera``.
    Raises:
      ValueError: a wrong shape, non-finite poses, a frame larger than the offscreen buffer, an unknown camera.
      RenderUnavailable: no OpenGL context (module docstring: ``MUJOCO_GL``).
    """
    validation.check_instance("model", model, mujoco.MjModel)
    qpos = np.asarray(qpos, dtype=float)
    validation.check_shape("qpos", qpos, (None, model.nq), f"T poses of the model's {model.nq} joint positions")
    validation.check_finite("qpos", qpos)
    height = validation.check_int("height", height, 1)
    width = validation.check_int("width", width, 1)
    buffer = (model.vis.global_.offheight, model.vis.global_.offwidth)
    if height > buffer[0] or width > buffer[1]:
        raise ValueError(f"height, width: expected at most the model's offscreen buffer {buffer}, got {(height, width)}")
    if camera is None:
        camera = tracking_camera(model) if "vehicle" in [model.body(b).name for b in range(model.nbody)] else -1
    elif isinstance(camera, str):
        if camera not in [model.camera(c).name for c in range(model.ncam)]:
            raise ValueError(f"camera: expected one of the model's cameras "
                             f"{[model.camera(c).name for c in range(model.ncam)]}, got {camera!r}")
    elif not isinstance(camera, mujoco.MjvCamera):
        raise ValueError(f"camera: expected None, a camera name or a mujoco.MjvCamera, got {type(camera).__name__}")
    data = mujoco.MjData(model)
    frames = np.zeros((qpos.shape[0], height, width, 3), np.uint8)
    with _renderer(model, height, width) as renderer:
        for k, q in enumerate(qpos):
            data.qpos[:] = q
            data.qvel[:] = 0.0
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera)
            frames[k] = renderer.render()
    return frames
