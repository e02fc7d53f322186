"""Keep Python's full garbage collections short in a process that serves or reads devices in real time.

A full (generation-2) collection walks every tracked object while it holds the GIL, so every thread
of the process waits: on this project's 2-core CI machine the ~66,000 objects that the imports and
the protocol simulators leave behind take 60-160 ms a collection, 6 to 16 control periods at
100 Hz. In the one-hour soak the simulators' process collected a few times an hour and each time
replies went out more than 100 ms late. :func:`freeze_startup_heap` collects once and moves what
survives (modules, classes, the long-lived device objects) to the permanent generation, so later
collections walk only what the session allocates since.

>>> import gc
>>> n = freeze_startup_heap()
>>> gc.get_freeze_count() >= n > 0
True
"""

from __future__ import annotations

import gc

__all__ = ["freeze_startup_heap"]


def freeze_startup_heap() -> int:
    """Collect, then freeze what is left out of later collections; returns how many objects were frozen.

    Call it once the process has imported and built what it will keep (before streaming starts): a
    frozen object is never collected, so a cycle among frozen objects that becomes garbage later
    stays in memory (it is freed by reference counting as ever if it holds no cycle). Calling it
    again freezes what was built since.
    """
    gc.collect()
    before = gc.get_freeze_count()
    gc.freeze()
    return gc.get_freeze_count() - before
