"""cProfile of each graph node process (``bench_scale.py --profile-nodes DIR``).

On ``PYTHONPATH`` (the bench puts this directory there), Python imports ``sitecustomize``
at start-up in every process of the graph; in a process started as ``python -m <node
module>`` it profiles the whole process and writes ``DIR/<module>.<pid>.prof`` at exit
(``MRTA_PROFILE_DIR``). Read with ``python -m pstats``. Wall-clock profiles by default: a
node's wait for DDS shows as ``rclpy wait``; with ``MRTA_PROFILE_CLOCK=cpu`` the clock is the
main thread's CPU time (``time.thread_time``), so a wait costs nothing and preemption by other
processes does not inflate a function (DDS's own threads are not counted).
"""
import os
import sys

_NODES = ("sim_node.node", "mrta_ros.nodes.task_buffer", "mrta_ros.nodes.planner", "mrta_ros.nodes.executor")
_argv = " ".join(getattr(sys, "orig_argv", []))
_node = next((m for m in _NODES if f"-m {m}" in _argv), None)
if _node and os.environ.get("MRTA_PROFILE_DIR"):
    import atexit
    import cProfile
    import time

    _clock = os.environ.get("MRTA_PROFILE_CLOCK", "wall")
    _profile = cProfile.Profile(time.thread_time) if _clock == "cpu" else cProfile.Profile()
    _profile.enable()

    def _dump():
        _profile.disable()
        _profile.dump_stats(os.path.join(os.environ["MRTA_PROFILE_DIR"], f"{_node}.{os.getpid()}.prof"))

    atexit.register(_dump)
