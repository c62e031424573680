"""Process plumbing the dispatcher and the nodes share, without importing rclpy.

- :data:`EXECUTORS`: the values of the nodes' ``executor`` parameter (``common.spin``), here so
  that the dispatcher can offer them as ``--executor`` choices before it imports rclpy.
- :func:`stop_on_signals`: SIGINT and SIGTERM only set a flag (the nodes' and the recorder's
  main loops stop on it, while their ROS context is still valid).
- :func:`die_with_parent`: a node started by the dispatcher (or by anything else that starts
  nodes through ``dispatcher.Child``, such as the tests and benchmarks) asks the kernel for a
  SIGINT when its parent dies, so that no node outlives a dispatcher that was killed.
"""
from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading

__all__ = ["EXECUTORS", "PARENT_PID_ENV", "die_with_parent", "stop_on_signals"]

EXECUTORS = ("single_threaded", "events")

#: Set by ``dispatcher.Child`` in each child's environment: the pid of the process that started it.
PARENT_PID_ENV = "MRTA_PARENT_PID"

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


@contextlib.contextmanager
def stop_on_signals(signals=(signal.SIGINT, signal.SIGTERM)):
    """Within the block, each of ``signals`` only sets the yielded ``threading.Event``; the
    previous handlers are back afterwards. (With rclpy's own handlers, SIGINT shuts the context
    down at once, and then nothing can be published any more: not the last held events, not
    the recorder's drained messages.)"""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda signum, frame: stop.set()) for sig in signals}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def die_with_parent(environ=None) -> bool:
    """If ``MRTA_PARENT_PID`` is set, have the kernel send this process SIGINT (the clean stop:
    :func:`stop_on_signals` in ``common.run_node``; the recorder then closes its bag) when that
    parent exits, however it exits (a SIGKILLed dispatcher included). If the parent is already
    gone, raise SIGINT now.

    Returns True if the request is in place; False when the variable is unset or malformed, or
    on a system without ``prctl`` (not Linux), where nothing changes.
    """
    environ = os.environ if environ is None else environ
    try:
        parent = int(environ.get(PARENT_PID_ENV, ""))
    except ValueError:
        return False
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGINT), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    # The parent may have died between our fork and the prctl call: then we were re-parented
    # already and no signal will come.
    if os.getppid() != parent:
        signal.raise_signal(signal.SIGINT)
    return True
