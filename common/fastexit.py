"""Leave a process without the interpreter's module teardown.

A process that imported torch spends about a second tearing its modules down after everything
it owns has been closed (measured on the 2-core development machine: 3.1-3.2 s for a process
that imports torch and zenoh and exits, 2.1-2.2 s when it skips the teardown). zenav's learner and
SAC's policy process pay that at the end of every run, one after the other, before the
supervisor can stop the actors. `exit_process` runs what a normal exit runs first and skips only
the teardown.
"""

from __future__ import annotations

import atexit
import os
import sys
import threading
from typing import NoReturn


def exit_process(code: int) -> NoReturn:
    """End this process with `code` as a normal exit would, minus the module teardown.

    In order, as `Py_FinalizeEx` does: non-daemon threads are joined and threading's exit hooks
    run (concurrent.futures' pools wait for their workers there), then the atexit functions
    (logging flushes and closes its files; multiprocessing runs its finalizers and joins its
    children), then stdout and stderr are flushed. Call it from the main thread, once the
    process's own cleanup is done."""
    threading._shutdown()  # type: ignore[attr-defined]  # what the interpreter calls first at exit
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):  # closed, or replaced by None
            pass
    os._exit(code)
