"""Process plumbing the dispatcher and the nodes share, without importing rclpy.

- :data:`EXECUTORS`: the values of the nodes' ``executor`` parameter (``common.spin``), here so
  that the dispatcher can offer them as ``--executor`` choices before it imports rclpy.
- :func:`stop_on_signals`: SIGINT and SIGTERM only set a flag (the nodes' and the recorder's
  main loops stop on it, while their ROS context is still valid).
- :func:`die_with_parent`: a node started by the dispatcher (or by anything else that starts
  nodes through ``dispatcher.Child``, such as the tests and benchmarks) asks the kernel for a
  SIGINT when its parent dies, so that no node outlives a dispatcher that was killed; and,
  should its clean stop then hang, it exits anyway ``MRTA_STOP_GRACE_S`` (60 s) later, with
  every thread's traceback in its log.
"""
from __future__ import annotations

import contextlib
import faulthandler
import os
import signal
import sys
import threading
import time

__all__ = ["EXECUTORS", "PARENT_PID_ENV", "STOP_GRACE_ENV", "die_with_parent", "stop_on_signals"]

EXECUTORS = ("single_threaded", "events")

#: Set by ``dispatcher.Child`` in each child's environment: the pid of the process that started it.
PARENT_PID_ENV = "MRTA_PARENT_PID"

#: Seconds a child may take for its clean stop once its parent is gone (default 60).
STOP_GRACE_ENV = "MRTA_STOP_GRACE_S"
DEFAULT_STOP_GRACE_S = 60.0
_BEAT_S = 0.5  # [s] how often the parent watch re-arms the watchdog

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

    # A process started in the background of a non-interactive shell inherits SIGINT ignored
    # (and Python then installs no handler): the parent-death SIGINT would be lost. It asked to
    # stop on that signal, so it must not ignore it.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGINT), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    _watch_parent(parent, environ)
    # The parent may have died between our fork and the prctl call: then we were re-parented
    # already and no signal will come.
    if os.getppid() != parent:
        signal.raise_signal(signal.SIGINT)
    return True


def _watch_parent(parent: int, environ) -> None:
    """The backstop for a clean stop that hangs (a node blocked in a call that never returns,
    which no Python signal handler can interrupt): a daemon thread keeps faulthandler's
    watchdog (a C thread: it needs no GIL) re-armed every ``_BEAT_S`` while the parent lives,
    and stops re-arming when it is gone. A process still there ``grace`` seconds later writes
    every thread's traceback to stderr (its log) and exits (status 1)."""
    try:
        grace_s = float(environ.get(STOP_GRACE_ENV, DEFAULT_STOP_GRACE_S))
    except ValueError:
        grace_s = DEFAULT_STOP_GRACE_S
    if not grace_s > 0:
        return

    def beat() -> None:
        while os.getppid() == parent:
            faulthandler.dump_traceback_later(grace_s + _BEAT_S, exit=True)
            time.sleep(_BEAT_S)

    if os.getppid() == parent:
        faulthandler.dump_traceback_later(grace_s + _BEAT_S, exit=True)
        threading.Thread(target=beat, name="mrta-parent-watch", daemon=True).start()
