"""The EGL context PyBullet's EGL renderer plugin draws in, held per twin.

The plugin (`eglRenderer`, bullet3's `EGLOpenGLWindow`) creates its context when it is
loaded, makes it current once, and never again; closing it makes no context current.
So in a process with two twins the first twin's frames were drawn in the second twin's
context (30-103 grey levels off), and after the second closed, the first drew with no
context at all (a segfault at its next frame), and a closing twin deleted its GL objects
in whichever context was current. `PluginContext` records the context right after the
plugin is loaded and makes it current again before each frame and before the client is
disconnected: any number of twins then render in one process as each would alone."""

from __future__ import annotations

import ctypes
import ctypes.util

from twin.errors import TwinError

_EGL_DRAW, _EGL_READ = 0x3059, 0x305A
_egl = None


def _lib():
    """libEGL, the library the plugin itself loads (one instance per process)."""
    global _egl
    if _egl is None:
        lib = ctypes.CDLL(ctypes.util.find_library("EGL") or "libEGL.so.1")
        for name in ("eglGetCurrentDisplay", "eglGetCurrentContext", "eglGetCurrentSurface"):
            getattr(lib, name).restype = ctypes.c_void_p
        lib.eglGetCurrentSurface.argtypes = [ctypes.c_int]
        lib.eglMakeCurrent.argtypes = [ctypes.c_void_p] * 4
        lib.eglMakeCurrent.restype = ctypes.c_uint
        _egl = lib
    return _egl


class PluginContext:
    """The EGL context current on this thread now (call it right after `loadPlugin`)."""

    def __init__(self):
        egl = _lib()
        self._handles = (egl.eglGetCurrentDisplay(), egl.eglGetCurrentSurface(_EGL_DRAW),
                         egl.eglGetCurrentSurface(_EGL_READ), egl.eglGetCurrentContext())
        if not self._handles[3]:
            raise TwinError("PyBullet's EGL plugin left no EGL context current")

    def make_current(self) -> None:
        if not _lib().eglMakeCurrent(*self._handles):
            raise TwinError("could not make the twin's EGL context current")
