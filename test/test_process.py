"""mrta_ros.runtime.process: die_with_parent (without ROS: plain child processes)."""
import os
import subprocess
import sys

from mrta_ros.runtime.process import PARENT_PID_ENV, die_with_parent

CHILD = ("import time\n"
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


# A node whose clean stop hangs holding the GIL (the SIGINT handler blocks in C via PyDLL: no
# Python signal handler or thread can run); it prints its pid, then stays alive.
HUNG_CHILD = ("import ctypes, os, signal, sys, time\n"
              "from mrta_ros.runtime.process import die_with_parent\n"
              "signal.signal(signal.SIGINT, lambda *a: ctypes.PyDLL(None).sleep(120))\n"
              "print(os.getpid(), die_with_parent(), flush=True)\n"
              "while True:\n"
              "    time.sleep(0.1)\n")
# Its parent: starts it, outlives the grace (the child must live on meanwhile), then dies.
PARENT = ("import os, subprocess, sys, time\n"
          "env = dict(os.environ, MRTA_PARENT_PID=str(os.getpid()))\n"
          "with open(sys.argv[1], 'w') as err:\n"
          "    child = subprocess.Popen([sys.executable, '-c', sys.argv[2]], env=env, stdout=subprocess.PIPE,\n"
          "                             stderr=err, text=True)\n"
          "    print(child.stdout.readline().strip(), flush=True)\n"
          "    time.sleep(3 * float(os.environ['MRTA_STOP_GRACE_S']))\n"
          "    print('child alive' if child.poll() is None else 'child gone', flush=True)\n"
          "    os._exit(0)\n")


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except OSError:
        return False


def test_a_child_whose_clean_stop_hangs_exits_after_the_grace_with_its_tracebacks(tmp_path):
    import time

    env = dict(os.environ, MRTA_STOP_GRACE_S="1.5")
    env.pop(PARENT_PID_ENV, None)
    err = tmp_path / "child.err"
    proc = subprocess.run([sys.executable, "-c", PARENT, str(err), HUNG_CHILD], env=env, capture_output=True,
                          text=True, timeout=60)
    first, status = proc.stdout.splitlines()
    pid, armed = first.split()
    assert armed == "True" and status == "child alive", proc.stdout + proc.stderr  # no kill while the parent lives
    deadline = time.monotonic() + 30  # ends a hung test only; the grace is 1.5 s
    while _alive(int(pid)):
        assert time.monotonic() < deadline, "the hung child outlived its parent"
        time.sleep(0.1)
    text = err.read_text()
    assert "Timeout" in text and "<lambda>" in text, text  # faulthandler: where it hung
