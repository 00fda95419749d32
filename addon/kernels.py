"""The kernels' background preparation (the core's ``warmup``), started when the add-on registers so that the
first render after an install or an update does not wait on compilation in front of a frozen image.
``LANTERN_WARMUP=0`` turns it off (each kernel then compiles on first use, as before)."""

from __future__ import annotations

import os
import threading

from .core import device as core_device
from .core import native

_warmup = None
_lock = threading.Lock()


def start() -> None:
    """Begin preparing kernels for the device renders will use (the GPU when Warp sees one)."""
    global _warmup
    if os.environ.get("LANTERN_WARMUP", "1") == "0":
        return
    with _lock:
        if _warmup is None:
            warmup = __import__(f"{native.__name__}.warmup", fromlist=["Warmup"])
            _warmup = warmup.Warmup(core_device.pick_device("auto")).start()


def status_line() -> str | None:
    """What the preparation is doing, for the UI and render stats (None when off or done)."""
    if _warmup is None or _warmup.finished:
        return None
    return f"Lantern: {_warmup.status.line()}"


def wait(on_wait=None, cancelled=None) -> bool:
    """Block until the kernels a first render needs are ready (a render that started early would compile them
    again beside the preparation), then hold the rest of the preparation until ``release``. ``on_wait(line)``
    is called a few times a second meanwhile; False (and nothing held) when ``cancelled()`` said stop first."""
    while _warmup is not None and not _warmup.wait_essential(0.25):
        if on_wait is not None:
            on_wait(status_line() or "")
        if cancelled is not None and cancelled():
            return False
    if _warmup is not None:
        _warmup.hold()
    return True


def release() -> None:
    if _warmup is not None:
        _warmup.release()
