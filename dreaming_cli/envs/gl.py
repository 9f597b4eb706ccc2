"""Headless OpenGL selection for MuJoCo rendering.

dm_control picks its rendering backend once, when `dm_control._render` is first imported, from
the `MUJOCO_GL` environment variable; left unset it tries GLFW, which fails without a display.
So the CLI calls `select_gl_backend()` before anything imports dm_control: the user's `MUJOCO_GL`
wins untouched, else EGL, else OSMesa. Nothing here runs at import time.

The package's own functions that import dm_control (task lookup, `make_env`) call
`ensure_gl_selected()` first, so the order of calls in a command cannot leave dm_control on GLFW.

The probes load the system libraries with ctypes in-process (no subprocess, no PyOpenGL, no
mujoco import), so a CLI call pays a few milliseconds for them.
"""
from __future__ import annotations

import ctypes
import os
import platform
import sys

from dreaming_cli.errors import GLUnavailableError

_EGL_PLATFORM_DEVICE_EXT = 0x313F
_EGL_CUDA_DEVICE_NV = 0x323A
_OSMESA_RGBA = 0x1908

# What to install, by backend, on Debian/Ubuntu.
_PACKAGES = {"egl": "libegl1 libgl1", "osmesa": "libosmesa6"}


def _load(*sonames: str) -> ctypes.CDLL | None:
    for soname in sonames:
        try:
            return ctypes.CDLL(soname)
        except OSError:
            continue
    return None


def _egl_devices() -> tuple[ctypes.CDLL, list[int]] | None:
    """libEGL and its devices (eglQueryDevicesEXT, dm_control's list and order); None without."""
    egl = _load("libEGL.so.1", "libEGL.so")
    if egl is None:
        return None
    get_proc = egl.eglGetProcAddress
    get_proc.restype, get_proc.argtypes = ctypes.c_void_p, [ctypes.c_char_p]
    query_ptr = get_proc(b"eglQueryDevicesEXT")
    if not query_ptr:
        return None
    query_devices = ctypes.CFUNCTYPE(
        ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_int)
    )(query_ptr)
    devices = (ctypes.c_void_p * 16)()
    count = ctypes.c_int(0)
    if not query_devices(16, devices, ctypes.byref(count)):
        return None
    return egl, list(devices[: count.value])


def cuda_ordinals_of_egl_devices() -> list[int | None]:
    """For each EGL device in dm_control's order, the CUDA device it is (NVIDIA's
    EGL_CUDA_DEVICE_NV attribute), or None (Mesa's devices, or a driver without the attribute)."""
    found = _egl_devices()
    if found is None:
        return []
    egl, devices = found
    get_proc = egl.eglGetProcAddress
    attrib_ptr = get_proc(b"eglQueryDeviceAttribEXT")
    if not attrib_ptr:
        return [None] * len(devices)
    query_attrib = ctypes.CFUNCTYPE(
        ctypes.c_uint, ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(ctypes.c_ssize_t))(attrib_ptr)
    ordinals: list[int | None] = []
    for device in devices:
        value = ctypes.c_ssize_t(-1)
        ordinals.append(int(value.value) if query_attrib(device, _EGL_CUDA_DEVICE_NV, ctypes.byref(value)) else None)
    return ordinals


def egl_device_for(cuda_index: int, ordinals: list[int | None]) -> int | None:
    """The position in dm_control's EGL device list of CUDA device `cuda_index`, from each EGL
    device's CUDA ordinal; None where no EGL device says it is that GPU."""
    return ordinals.index(cuda_index) if cuda_index in ordinals else None


def follow_cuda_device(index: int) -> str | None:
    """Render on the GPU that trains: set `MUJOCO_EGL_DEVICE_ID` to the EGL device of CUDA device
    `index`, for this process and the env workers it starts, before dm_control's first render.
    Left alone where the user set it, where the backend is not EGL, or where no EGL device is
    that GPU (dm_control then takes the first device that initialises). Returns the value set."""
    if os.environ.get("MUJOCO_GL") != "egl" or "MUJOCO_EGL_DEVICE_ID" in os.environ:
        return None
    device = egl_device_for(index, cuda_ordinals_of_egl_devices())
    if device is None:
        return None
    os.environ["MUJOCO_EGL_DEVICE_ID"] = str(device)
    return str(device)


def probe_egl() -> bool:
    """True when a headless EGL display initialises on some device (as dm_control's EGL
    renderer does it: eglQueryDevicesEXT + eglGetPlatformDisplayEXT) and desktop GL loads."""
    found = _egl_devices()
    if found is None or _load("libOpenGL.so.0", "libGL.so.1") is None:
        return False
    egl, devices = found
    display_ptr = egl.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
    if not display_ptr:
        return False
    platform_display = ctypes.CFUNCTYPE(
        ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p
    )(display_ptr)
    egl.eglInitialize.restype = ctypes.c_uint
    egl.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    for device in devices:
        display = platform_display(_EGL_PLATFORM_DEVICE_EXT, device, None)
        # No eglTerminate: the device display is shared process-wide, and terminating it
        # would break dm_control's contexts if its renderer is already up.
        if display and egl.eglInitialize(display, None, None):
            return True
    return False


def probe_osmesa() -> bool:
    """True when libOSMesa loads and creates a software context."""
    osmesa = _load("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")
    if osmesa is None:
        return False
    create = osmesa.OSMesaCreateContextExt
    create.restype = ctypes.c_void_p
    create.argtypes = [ctypes.c_uint, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_void_p]
    context = create(_OSMESA_RGBA, 24, 0, 0, None)
    if not context:
        return False
    osmesa.OSMesaDestroyContext.argtypes = [ctypes.c_void_p]
    osmesa.OSMesaDestroyContext(context)
    return True


def select_gl_backend() -> str:
    """Set `MUJOCO_GL` (and `PYOPENGL_PLATFORM`) for headless rendering; return the backend.

    Order: a `MUJOCO_GL` the user set, untouched; on macOS/Windows, dm_control's own default
    (GLFW); else EGL, else OSMesa (a user-set `PYOPENGL_PLATFORM` names the one to try first),
    else `GLUnavailableError` naming the packages to install. Once dm_control's renderer is
    imported its choice is final: it is returned unchanged (the error still comes where no
    headless GL works at all).
    """
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    if platform.system() != "Linux":
        return "glfw"
    probes = {"egl": probe_egl, "osmesa": probe_osmesa}  # looked up per call: tests patch them
    # A PyOpenGL platform the user chose goes first: dm_control refuses a mismatched pair.
    preferred = os.environ.get("PYOPENGL_PLATFORM", "")
    for backend in sorted(probes, key=lambda name: (name != preferred, name != "egl")):
        if probes[backend]():
            render = sys.modules.get("dm_control._render")
            if render is not None:
                return str(render.BACKEND)
            os.environ["MUJOCO_GL"] = backend
            os.environ["PYOPENGL_PLATFORM"] = backend
            return backend
    raise GLUnavailableError(
        "No headless OpenGL for MuJoCo rendering: neither EGL nor OSMesa works. Install "
        f"`{_PACKAGES['egl']}` (EGL) or `{_PACKAGES['osmesa']}` (OSMesa), e.g. "
        f"`sudo apt-get install {_PACKAGES['egl']}`, or set MUJOCO_GL yourself."
    )


def ensure_gl_selected() -> None:
    """Called by this package's functions right before they import dm_control, which fixes the
    backend: choose it as `select_gl_backend` would, or, where no GL works, leave the choice to
    dm_control. Looking tasks up needs no rendering; a command that renders calls
    `select_gl_backend()` itself and gets the clear error."""
    try:
        select_gl_backend()
    except GLUnavailableError:
        pass
