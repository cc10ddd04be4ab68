"""The one place a GL context is made (headless EGL), and the check that follows every pass."""

from __future__ import annotations

import os
import threading

from ..errors import BackendError, BackendUnavailable

DEBIAN_PACKAGES = "libegl1 libgl1-mesa-dri libgles2"
REQUIRE = 400  # GLSL 4.00: sampler arrays indexed in a loop (a batch of shadow maps per pass)

_lock = threading.Lock()
_cached = None  # (pid, thread id, context): a context is current in the thread that made it


def create_context():
    """A new standalone GL context on EGL (a GPU when one is present, else Mesa llvmpipe).

    Raises BackendUnavailable naming the Debian packages when moderngl, EGL or a GL driver is
    missing.
    """
    try:
        import moderngl
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise BackendUnavailable(f"moderngl is not installed ({exc}); run `make install`") from None
    try:
        ctx = moderngl.create_standalone_context(require=REQUIRE, backend="egl")  # type: ignore[arg-type]
    except Exception as exc:  # glcontext raises plain Exception for every EGL failure
        raise BackendUnavailable(
            f"headless OpenGL (EGL) cannot start: {_first_line(exc)}. The GL bake needs EGL and a "
            f"GL {REQUIRE // 100}.{REQUIRE % 100 // 10} driver (a GPU driver, or Mesa llvmpipe on the CPU): "
            f"apt-get install {DEBIAN_PACKAGES}") from None
    # a framebuffer that lives as long as the context: moderngl re-binds the last used one after
    # a clear, and re-binding a deleted one is GL_INVALID_OPERATION, so passes end on this one
    ctx.extra = {"rest_fbo": ctx.simple_framebuffer((1, 1))}
    check(ctx, "creating the context")
    return ctx


def rest(ctx) -> None:
    """Bind the context's long-lived framebuffer (before releasing a pass's own)."""
    ctx.extra["rest_fbo"].use()


def get_context():
    """The process's shared context, made on first use.

    Making an EGL context costs tens of milliseconds and a driver instance, so bakes in one
    process share it; a forked child or another thread gets its own, since a context is
    current only in the thread that made it.
    """
    global _cached
    key = (os.getpid(), threading.get_ident())
    with _lock:
        if _cached is None or _cached[:2] != key:
            _cached = (*key, create_context())
        return _cached[2]


def renderer(ctx) -> str:
    """'GL_RENDERER (GL_VERSION)' of a context, for manifests and reports."""
    return f"{ctx.info.get('GL_RENDERER', '?')} ({ctx.info.get('GL_VERSION', '?')})"


def check(ctx, what: str) -> None:
    """Raise BackendUnavailable when the GL error flag is set after `what` (reading clears it)."""
    err = ctx.error
    if err != "GL_NO_ERROR":
        raise BackendError(f"OpenGL error after {what}: {err} (renderer {renderer(ctx)})")


def _first_line(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:300] if text else type(exc).__name__
