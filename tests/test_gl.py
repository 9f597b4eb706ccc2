"""Headless GL selection: the user's MUJOCO_GL wins, EGL then OSMesa, one clear line otherwise."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import pytest

from dreaming_cli.envs import gl
from dreaming_cli.errors import GLUnavailableError, UserError

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="EGL/OSMesa probing is Linux-only")


@pytest.fixture
def fresh(monkeypatch):
    """A process as the CLI starts it: no MUJOCO_GL, dm_control's renderer not yet imported."""
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.delitem(sys.modules, "dm_control._render", raising=False)
    return monkeypatch


def _fail_if_called():
    raise AssertionError("probed although the choice was made")


def test_a_user_set_value_is_respected_untouched(fresh):
    fresh.setenv("MUJOCO_GL", "osmesa")
    fresh.setattr(gl, "probe_egl", _fail_if_called)
    fresh.setattr(gl, "probe_osmesa", _fail_if_called)
    assert gl.select_gl_backend() == "osmesa"
    assert os.environ["MUJOCO_GL"] == "osmesa" and "PYOPENGL_PLATFORM" not in os.environ


def test_egl_is_preferred(fresh):
    fresh.setattr(gl, "probe_egl", lambda: True)
    fresh.setattr(gl, "probe_osmesa", lambda: True)
    assert gl.select_gl_backend() == "egl"
    assert (os.environ["MUJOCO_GL"], os.environ["PYOPENGL_PLATFORM"]) == ("egl", "egl")


def test_falls_back_to_osmesa_when_egl_fails(fresh):
    fresh.setattr(gl, "probe_egl", lambda: False)
    fresh.setattr(gl, "probe_osmesa", lambda: True)
    assert gl.select_gl_backend() == "osmesa"
    assert (os.environ["MUJOCO_GL"], os.environ["PYOPENGL_PLATFORM"]) == ("osmesa", "osmesa")


def test_a_user_set_pyopengl_platform_is_tried_first(fresh):
    fresh.setenv("PYOPENGL_PLATFORM", "osmesa")
    fresh.setattr(gl, "probe_egl", lambda: True)
    fresh.setattr(gl, "probe_osmesa", lambda: True)
    assert gl.select_gl_backend() == "osmesa"


def test_one_clear_line_when_neither_works(fresh):
    fresh.setattr(gl, "probe_egl", lambda: False)
    fresh.setattr(gl, "probe_osmesa", lambda: False)
    with pytest.raises(GLUnavailableError) as error:
        gl.select_gl_backend()
    message = str(error.value)
    assert isinstance(error.value, UserError) and "\n" not in message
    assert "libegl1" in message and "libgl1" in message and "libosmesa6" in message
    assert "MUJOCO_GL" not in os.environ


def test_once_dm_control_rendering_is_imported_its_choice_stands(fresh):
    fresh.setitem(sys.modules, "dm_control._render", type(sys)("fake_render"))
    sys.modules["dm_control._render"].BACKEND = "osmesa"
    fresh.setattr(gl, "probe_egl", lambda: True)
    assert gl.select_gl_backend() == "osmesa" and "MUJOCO_GL" not in os.environ
    fresh.setattr(gl, "probe_egl", lambda: False)
    fresh.setattr(gl, "probe_osmesa", lambda: False)
    with pytest.raises(GLUnavailableError):  # still the clear error where nothing can render
        gl.select_gl_backend()


def test_ensure_chooses_like_select_but_never_raises(fresh):
    """What the registry and make_env call before importing dm_control."""
    fresh.setattr(gl, "probe_egl", lambda: False)
    fresh.setattr(gl, "probe_osmesa", lambda: False)
    gl.ensure_gl_selected()
    assert "MUJOCO_GL" not in os.environ
    fresh.setattr(gl, "probe_osmesa", lambda: True)
    gl.ensure_gl_selected()
    assert os.environ["MUJOCO_GL"] == "osmesa"


def test_the_real_probes_answer_quickly():
    """In-process ctypes probes: cheap enough to run on every CLI call."""
    for probe in (gl.probe_egl, gl.probe_osmesa):
        start = time.perf_counter()
        assert isinstance(probe(), bool)
        assert time.perf_counter() - start < 1.0


def _run(code: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], env=env, capture_output=True, text=True,
        timeout=120,
    )


def test_importing_the_package_selects_nothing():
    """MUJOCO_GL is never set, and dm_control never imported, by importing our modules: the CLI
    must be able to choose the backend before dm_control fixes it."""
    result = _run("""
        import os, sys
        import dreaming_cli.cli, dreaming_cli.envs.factory, dreaming_cli.envs.registry
        import dreaming_cli.envs.wrappers, dreaming_cli.envs.gl, dreaming_cli.commands.tasks
        assert "MUJOCO_GL" not in os.environ, os.environ["MUJOCO_GL"]
        heavy = ("dm_control._render", "dm_control.mujoco", "mujoco")
        leaked = [m for m in heavy if m in sys.modules]
        assert not leaked, leaked
    """)
    assert result.returncode == 0, result.stderr


def test_a_selected_backend_really_renders():
    """End to end in a fresh process with MUJOCO_GL unset, as a user's shell would have it."""
    if not (gl.probe_egl() or gl.probe_osmesa()):
        pytest.skip("no headless GL on this machine")
    result = _run("""
        from dreaming_cli.envs.gl import select_gl_backend
        backend = select_gl_backend()
        from dm_control import suite, _render
        assert _render.BACKEND == backend, (_render.BACKEND, backend)
        image = suite.load("cartpole", "swingup").physics.render(32, 32, camera_id=0)
        assert image.shape == (32, 32, 3) and image.std() > 0
        print(backend)
    """)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() in ("egl", "osmesa")


@pytest.mark.parametrize("name", ["walker-run", "walker-walk", "ur5-reach"])
def test_looking_up_or_building_a_task_first_still_renders(name):
    """A command that resolves or builds a task before calling select_gl_backend (the registry
    and make_env import dm_control) still gets a headless backend, not dm_control's GLFW."""
    if not (gl.probe_egl() or gl.probe_osmesa()):
        pytest.skip("no headless GL on this machine")
    result = _run(f"""
        from dreaming_cli.envs import registry, make_env
        registry.resolve({name!r})
        env = make_env({name!r}, seed=0)
        from dreaming_cli.envs.gl import select_gl_backend
        from dm_control import _render
        assert select_gl_backend() == _render.BACKEND != "glfw", _render.BACKEND
        assert env.reset().observation["image"].std() > 0
    """)
    assert result.returncode == 0, result.stderr


def test_the_egl_device_is_the_one_that_is_the_cuda_device():
    """`--device cuda:N` renders on GPU N: the EGL device whose EGL_CUDA_DEVICE_NV is N, wherever
    it sits in EGL's list (Mesa's devices have no CUDA ordinal)."""
    assert gl.egl_device_for(1, [None, 0, 1]) == 2
    assert gl.egl_device_for(0, [1, 0]) == 1
    assert gl.egl_device_for(2, [0, 1, None]) is None
    assert gl.egl_device_for(0, []) is None


def test_following_the_cuda_device_keeps_the_users_choice_and_other_backends(monkeypatch):
    monkeypatch.setattr(gl, "cuda_ordinals_of_egl_devices", lambda: [None, 0, 1])
    monkeypatch.setattr(os, "environ", {**os.environ, "MUJOCO_GL": "egl"})  # this test's own
    os.environ.pop("MUJOCO_EGL_DEVICE_ID", None)
    assert gl.follow_cuda_device(1) == "2" and os.environ["MUJOCO_EGL_DEVICE_ID"] == "2"
    os.environ["MUJOCO_EGL_DEVICE_ID"] = "0"  # the user's, kept
    assert gl.follow_cuda_device(1) is None and os.environ["MUJOCO_EGL_DEVICE_ID"] == "0"
    del os.environ["MUJOCO_EGL_DEVICE_ID"]
    assert gl.follow_cuda_device(5) is None and "MUJOCO_EGL_DEVICE_ID" not in os.environ
    os.environ["MUJOCO_GL"] = "osmesa"
    assert gl.follow_cuda_device(1) is None and "MUJOCO_EGL_DEVICE_ID" not in os.environ


def test_this_machines_egl_devices_are_listed():
    """The real query on this machine's libEGL: one entry per device, an int or None each."""
    ordinals = gl.cuda_ordinals_of_egl_devices()
    assert all(o is None or (isinstance(o, int) and o >= 0) for o in ordinals)
    if gl.probe_egl():
        assert ordinals

