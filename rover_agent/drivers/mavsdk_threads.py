"""Python thread states kept on MAVSDK's own threads, so that a callback does not build one each time.

MAVSDK calls its subscribers from threads it started itself, through ctypes. CPython knows
nothing of such a thread, and ctypes gives it a thread state for the length of each call: it
allocates one, maps a 16 KiB frame stack for it, and unmaps and frees both as the call returns.
The telemetry's three callbacks fed by each position (ten a second) paid that every time: of
the thread that runs them, more than half its CPU.

``on_mavsdk_thread`` makes a callback take one more hold on its thread's state the first time it
runs there, so that the state outlives the call and every later callback on that thread finds
it. A kept state is never deleted: deleting another thread's state is not safe on every
CPython (from 3.12 it unbinds the deleting thread's own), and the thread that owns it is
MAVSDK's, which ends inside the library. So a process keeps at most ``KEEP_AT_MOST`` of them:
4.4 KiB of resident memory each, with the dummy ``threading`` entry each such thread leaves
listed (measured over 160 kept states of ended threads), 16 KiB more mapped. A state is
kept for each instance the vehicle was heard on, and an instance is rebuilt only after an
outage of ``rebuild_after_s``: a rover at the edge of its radio's range reaches the cap after
16 such outages. Past the cap, callbacks pay for a state of their own each time, as before, and
the cap is the first thing looked at, so they pay nothing more. (A thread some other C
extension started looks the same as MAVSDK's, and would be given a kept state too.)
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Callable
from typing import ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")

KEEP_AT_MOST = 16

# A private handle (indexing makes a new one), so no other user of ``ctypes.pythonapi`` sees its
# signature changed. A PyDLL function holds the GIL through the call, as this one needs.
_gil_ensure = ctypes.pythonapi["PyGILState_Ensure"]
_gil_ensure.argtypes = []
_gil_ensure.restype = ctypes.c_int

_seen = threading.local()  # lives in the thread state: set on a thread once it has been looked at
_lock = threading.Lock()  # callbacks of several instances' threads may look at once
_kept = 0


def kept() -> int:
    """How many thread states this process keeps for MAVSDK's threads."""
    return _kept


def on_mavsdk_thread(fn: Callable[P, R]) -> Callable[P, R]:
    """``fn``, keeping the state of the thread it is called on the first time there."""

    def call(*args: P.args, **kwargs: P.kwargs) -> R:
        if not getattr(_seen, "here", False):
            _keep_this_thread()
        return fn(*args, **kwargs)

    return call


def _keep_this_thread() -> None:
    global _kept
    if _kept >= KEEP_AT_MOST:
        return  # not marked: this state goes with the call, and the next call looks again
    # A thread Python started (a test calling back by hand) keeps its own state anyway.
    if not isinstance(threading.current_thread(), threading._DummyThread):
        _seen.here = True
        return
    with _lock:
        if _kept >= KEEP_AT_MOST:
            return
        _kept += 1
    _gil_ensure()  # the hold that outlives this call: never released on this thread
    _seen.here = True
