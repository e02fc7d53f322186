"""Keep Python's full garbage collections short in a process that serves or reads devices in real time.

A full (generation-2) collection walks every tracked object while it holds the GIL, so every thread
of the process waits: on a 2-core VM the ~66,000 objects that the imports and the protocol
simulators leave behind took 63-78 ms a collection, 6 to 8 control periods at 100 Hz, and in a
12-minute soak the replies the simulators served during one went out more than 100 ms late.
:func:`freeze_startup_heap` collects once and moves what survives (modules, classes, the long-lived
device objects) to the permanent generation, so later collections walk only what was allocated since.

>>> import gc
>>> gc.unfreeze()  # from a clean state: nothing frozen yet
>>> freeze_startup_heap() > 1000 < gc.get_freeze_count()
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
