"""Joining worker threads safely on the way out, even when a Ctrl-C cut their start short; and the one
hand-off every bounded queue between threads uses (wait in simulation, drop on a real bench).

A ``KeyboardInterrupt`` can land between ``self._thread = Thread(...)`` and the thread's start; a stop
path that then calls ``join`` raises ``RuntimeError: cannot join thread before it is started``, and
that error replaces the Ctrl-C the user sent. Every stop path joins through :func:`join_started`.

>>> import threading
>>> join_started(threading.Thread(target=lambda: None))  # never started: nothing to wait for
True
"""

from __future__ import annotations

import queue
import threading
from typing import Any

__all__ = ["join_started", "put_or_drop"]


def join_started(thread: threading.Thread | None, timeout_s: float | None = None) -> bool:
    """Wait for ``thread`` if it was started and is not the caller; True when it is no longer running.

    An unstarted thread (``ident`` unset) is not waited for: its stop flag is set before this call,
    so should it still start it returns at once (every worker thread here is a daemon).
    """
    if thread is None or thread.ident is None or thread is threading.current_thread():
        return True
    thread.join(timeout_s)
    return not thread.is_alive()


def put_or_drop(q: queue.Queue[Any], item: Any, *, block: bool) -> bool:
    """Put ``item`` on ``q``: wait for room when ``block`` (a simulated bench loses nothing), else only if there
    is room now (a real device is never held up); False when it was dropped, for the caller to count.

    >>> q = queue.Queue(maxsize=1); put_or_drop(q, 1, block=False), put_or_drop(q, 2, block=False)
    (True, False)
    """
    if block:
        q.put(item)
        return True
    try:
        q.put_nowait(item)
    except queue.Full:
        return False
    return True
