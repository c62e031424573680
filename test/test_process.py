"""mrta_ros.runtime.process: die_with_parent (without ROS: plain child processes)."""
import os
import subprocess
import sys

from mrta_ros.runtime.process import PARENT_PID_ENV, die_with_parent

# The child first restores Python's own SIGINT handler: started from a background job
# (`make test &`), a process inherits SIGINT ignored, and the raised SIGINT would then do
# nothing (the nodes install their own handlers in run_node, so they do not depend on it).
CHILD = ("import signal, time\n"
         "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
         "from mrta_ros.runtime.process import die_with_parent\n"
         "print(die_with_parent(), flush=True)\n"
         "time.sleep(0.5)\n"
         "print('alive', flush=True)\n")


def _run(parent_pid):
    env = dict(os.environ)
    env.pop(PARENT_PID_ENV, None)
    if parent_pid is not None:
        env[PARENT_PID_ENV] = str(parent_pid)
    return subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=60)


def test_without_the_variable_nothing_changes():
    assert die_with_parent({}) is False
    assert die_with_parent({PARENT_PID_ENV: "not a pid"}) is False
    proc = _run(None)
    assert proc.returncode == 0 and proc.stdout.split() == ["False", "alive"], proc.stdout + proc.stderr


def test_with_its_real_parent_the_child_runs_on():
    proc = _run(os.getpid())  # subprocess.run's child: this process is its parent
    assert proc.returncode == 0 and proc.stdout.split() == ["True", "alive"], proc.stdout + proc.stderr


def test_a_child_whose_parent_is_already_gone_stops_at_once():
    # the parent it was told about is not its parent: it was re-parented, the SIGINT will never
    # come, so it raises it itself (KeyboardInterrupt) instead of running on
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    proc = _run(int(dead.stdout))
    assert "alive" not in proc.stdout and proc.returncode != 0, proc.stdout + proc.stderr
    assert "KeyboardInterrupt" in proc.stderr
