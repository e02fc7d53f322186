"""Run an iterator one stage ahead on its own thread, so two stages of the per-frame work overlap.

The estimator's per-frame work is a chain (read and prepare a frame, then its flow, then the solve);
on a machine with two cores the preparation of frame t+1 (decoding, instrument and highlight masks,
registration: OpenCV and numpy, which release the GIL) can run while frame t's flow is computed.
Items come out in order, an exception in the producer is raised in the consumer at the point it
occurred, and closing the consumer stops the producer. The results are those of the plain loop: only
when each step runs changes.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import TypeVar

__all__ = ["read_ahead"]

T = TypeVar("T")
_DONE = object()


class _Raised:
    def __init__(self, exc: BaseException):
        self.exc = exc


def read_ahead(items: Iterable[T], depth: int = 2, *, name: str = "read-ahead") -> Iterator[T]:
    """Yield what ``items`` yields, produced by a background thread at most ``depth`` items ahead.

    >>> list(read_ahead(iter(range(5))))
    [0, 1, 2, 3, 4]
    >>> def bad():
    ...     yield 1
    ...     raise ValueError("frame 1 is broken")
    >>> it = read_ahead(bad()); next(it)
    1
    >>> next(it)
    Traceback (most recent call last):
    ValueError: frame 1 is broken
    """
    out: queue.Queue[object] = queue.Queue(maxsize=max(1, depth))
    stop = threading.Event()

    def put(item: object) -> bool:
        while not stop.is_set():
            try:
                out.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put(item):
                    return
        except BaseException as exc:  # handed to the consumer, raised there
            put(_Raised(exc))
            return
        finally:  # a generator stops here, in its own thread: a read-ahead inside it stops its producer in turn
            close = getattr(items, "close", None)
            if close is not None:
                close()
        put(_DONE)

    thread = threading.Thread(target=produce, name=name, daemon=True)
    thread.start()
    try:
        while True:
            item = out.get()
            if item is _DONE:
                return
            if isinstance(item, _Raised):
                raise item.exc
            yield item  # type: ignore[misc]
    finally:
        stop.set()  # the producer ends at its next item; one waiting for a live frame that never comes is a daemon
        thread.join(timeout=1.0)
