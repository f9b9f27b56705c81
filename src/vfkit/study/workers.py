"""Worker processes that end with the process that started them.

A pool's spawned workers outlive a parent killed outright (SIGKILL, an out-of-memory kill, a
closed terminal's SIGHUP on some set-ups): blocked on their task queue, they would hold their
memory, and any trial they were running would go on writing, until the machine restarts.
:func:`die_with_parent`, a pool's initializer, starts a thread in the worker that ends it
once its parent is gone (its parent process id changes when the parent dies).
"""

from __future__ import annotations

import os
import threading

#: How often a worker looks for its parent (s).
PARENT_CHECK_S = 0.5


def die_with_parent() -> None:
    """In a worker process: end it (exit status 1) once the process that started it has
    ended; returns at once."""
    parent = os.getppid()
    stop = threading.Event()

    def watch() -> None:
        while not stop.wait(PARENT_CHECK_S):
            if os.getppid() != parent:
                os._exit(1)  # noqa: SLF001 - no clean-up: the parent that wanted it is gone

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()
