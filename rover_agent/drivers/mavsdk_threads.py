"""Python thread states kept on MAVSDK's own threads, so that a callback does not build one each time.

MAVSDK calls its subscribers from threads it started itself, through ctypes. CPython knows
nothing of such a thread, and ctypes gives it a thread state for the length of each call: it
allocates one, maps a 16 KiB frame stack for it, and unmaps and frees both as the call returns.
The telemetry's three callbacks fed by each position (ten a second) paid that every time: of
the thread that runs them, more than half its CPU.

``ThreadStates.wrap`` makes a callback take one more hold on its thread's state the first time
it runs there, so that the state outlives the call and every later callback on that thread
finds it. ``release`` deletes those states once their threads are gone: a session calls it
after destroying its MAVSDK instance, which joins the instance's threads, so that an outage's
rebuild (every few seconds on a flapping link) leaves nothing behind.
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Callable
from typing import ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")

# Private handles (indexing makes a new one), so no other user of ``ctypes.pythonapi`` sees
# these signatures changed. A PyDLL function holds the GIL through the call, as these need.
_gil_ensure = ctypes.pythonapi["PyGILState_Ensure"]
_gil_ensure.argtypes = []
_gil_ensure.restype = ctypes.c_int
_this_thread_state = ctypes.pythonapi["PyGILState_GetThisThreadState"]
_this_thread_state.argtypes = []
_this_thread_state.restype = ctypes.c_void_p
_state_clear = ctypes.pythonapi["PyThreadState_Clear"]
_state_clear.argtypes = [ctypes.c_void_p]
_state_clear.restype = None
_state_delete = ctypes.pythonapi["PyThreadState_Delete"]
_state_delete.argtypes = [ctypes.c_void_p]
_state_delete.restype = None


class ThreadStates:
    """The thread states kept for one MAVSDK instance's threads, until they are gone."""

    def __init__(self) -> None:
        self._seen = threading.local()  # lives in the thread state: set once it is kept
        self._lock = threading.Lock()  # several of the instance's threads may call back at once
        self._kept: list[int] = []  # the states' addresses

    def wrap(self, fn: Callable[P, R]) -> Callable[P, R]:
        """``fn``, keeping the state of the thread it is called on the first time there."""
        seen = self._seen

        def on_mavsdk_thread(*args: P.args, **kwargs: P.kwargs) -> R:
            if not getattr(seen, "here", False):
                self._keep()
            return fn(*args, **kwargs)

        return on_mavsdk_thread

    @property
    def kept(self) -> int:
        """How many thread states are kept now."""
        with self._lock:
            return len(self._kept)

    def _keep(self) -> None:
        self._seen.here = True
        # A thread Python started (a test calling back by hand) owns its state already; only a
        # foreign thread's is made per call, and only such a state is ours to delete later.
        if not isinstance(threading.current_thread(), threading._DummyThread):
            return
        _gil_ensure()  # the hold that outlives this call: it is never released on this thread
        with self._lock:
            self._kept.append(_this_thread_state())

    def release(self) -> None:
        """Delete the kept states. Only once their threads have ended (the instance destroyed):
        a thread still running on a deleted state would crash the process at its next call."""
        with self._lock:
            kept, self._kept = self._kept, []
        for state in kept:
            _state_clear(state)
            _state_delete(state)
