"""Shared test helpers. Tests import the *installed* package (make test runs from test/).

DDS isolation: every test that starts rclpy nodes takes its ROS domain id from
:func:`new_domain_id` (the ``ros_domain`` fixture), an id of its own in the block
``base + 1 .. base + DOMAIN_BLOCK`` where ``base`` is the caller's ``ROS_DOMAIN_ID``
(the Makefile's default 42 when unset; CI's .ci/run sets 57, so CI uses 58..97). The
caller's own id (where a ``make run`` may live) and the Makefile default 42 are never
handed out. Subprocess environments come from :func:`ros_env`; no test changes
``os.environ`` for the tests after it.
"""
import itertools
import os
import signal
import subprocess
import sys

import pytest

os.environ.setdefault("ROS_LOG_DIR", os.path.join(os.environ.get("TMPDIR", "/tmp"), "mrta_ros_test_logs"))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))



def stop_processes(procs, logs=(), *, one_by_one: bool = False, timeout_s: float = 30.0) -> None:
    """Stop the test's own node processes as a user would: SIGINT to each live one, then wait
    ``timeout_s`` and SIGKILL what is still running; close the ``logs`` files after. With
    ``one_by_one`` each process is stopped before the next is signalled, in the order given
    (a recorder last drains what the others published)."""
    procs = [p for p in procs if p is not None]

    def wait(p):
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()

    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            if one_by_one:
                wait(p)
    for p in procs:
        wait(p)
    for f in logs:
        f.close()


NODE_MODULES = {"sim_node.node": "fleet_sim", "mrta_ros.nodes.task_buffer": "task_buffer",
                "mrta_ros.nodes.planner": "planner", "mrta_ros.nodes.executor": "executor",
                "mrta_ros.nodes.recorder": "recorder", "mrta_ros.nodes.composed": "composed"}


def node_children(pid: int) -> dict:
    """A dispatcher's child node processes (by their ``python -m`` module): node name -> pid."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            if ppid != pid:
                continue
            with open(f"/proc/{d}/cmdline", "rb") as f:
                argv = f.read().decode(errors="replace").split("\0")
        except (OSError, ValueError, IndexError):
            continue
        for mod, name in NODE_MODULES.items():
            if mod in argv:
                out[name] = int(d)
    return out


def delivered_in_store(store_path) -> int:
    """Deliveries the task buffer's store holds so far (read-only; 0 before it exists)."""
    import sqlite3

    if not os.path.exists(store_path):
        return 0
    try:
        db = sqlite3.connect(f"file:{store_path}?mode=ro", uri=True, timeout=1.0)
        try:
            return db.execute("SELECT COUNT(*) FROM events WHERE event = 'delivered'").fetchone()[0]
        finally:
            db.close()
    except sqlite3.Error:
        return 0

def scenario_doc(robots, tasks, docks, floor=(12.0, 12.0)):
    """A scenario document from compact tuples: robots (x, y[, soc]), tasks (arrival, o, d)."""
    return {
        "floor": list(floor),
        "robots": [{"id": f"r{i}", "x": r[0], "y": r[1], "soc": r[2] if len(r) > 2 else 1.0}
                   for i, r in enumerate(robots)],
        "docks": [{"id": f"d{k}", "x": d[0], "y": d[1]} for k, d in enumerate(docks)],
        "tasks": [{"id": f"t{i}", "arrival": a, "origin": list(o), "destination": list(d)}
                  for i, (a, o, d) in enumerate(tasks)],
    }


def live_processes(environ_entry: str, cmd_contains=()) -> list:
    """Pids of live (not zombie) processes other than this one whose environment holds
    ``environ_entry`` (``"NAME=value"``) and, if ``cmd_contains`` is given, whose command line
    contains one of those byte strings. They are found even after being re-parented."""
    mark, me, found = environ_entry.encode(), str(os.getpid()), []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or pid == me:
            continue
        try:
            with open(f"/proc/{pid}/stat", "rb") as f:
                state = f.read().rsplit(b")", 1)[1].split()[0]
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read()
            with open(f"/proc/{pid}/environ", "rb") as f:
                environ = f.read().split(b"\0")
        except (OSError, IndexError):
            continue
        if state != b"Z" and mark in environ and (not cmd_contains or any(c in cmd for c in cmd_contains)):
            found.append(int(pid))
    return found


@pytest.fixture
def repo_root():
    return REPO


MAKEFILE_DEFAULT_DOMAIN = 42
DOMAIN_BLOCK = 40  # the ids a session hands out: base+1 .. base+40, in turn
MAX_DOMAIN_ID = 232  # Fast DDS on Linux: 7400 + 250 * id + offsets must stay below 65536
_domain_offsets = itertools.count(0)


def _base_domain() -> int:
    raw = os.environ.get("ROS_DOMAIN_ID", "").strip() or str(MAKEFILE_DEFAULT_DOMAIN)
    try:
        return int(raw)
    except ValueError:
        raise RuntimeError(f"ROS_DOMAIN_ID={raw!r} is not an integer") from None


def new_domain_id() -> int:
    """A ROS domain id no live process of this machine is on: the next one, in turn, of the block
    ``base + 1 .. base + DOMAIN_BLOCK`` above the caller's ``ROS_DOMAIN_ID``, skipping the
    Makefile's default 42 (a concurrent ``make run``). The block wraps around: an id comes back
    only after a whole turn (tens of tests later) and only if no process left from its last test
    still carries it in its environment, so nothing of an earlier graph joins the new one."""
    base = _base_domain()
    if base + DOMAIN_BLOCK > MAX_DOMAIN_ID:
        raise RuntimeError(f"ROS_DOMAIN_ID={base}: the test block {base + 1}..{base + DOMAIN_BLOCK} "
                           f"goes past {MAX_DOMAIN_ID}; use a base of at most {MAX_DOMAIN_ID - DOMAIN_BLOCK}")
    for _ in range(DOMAIN_BLOCK):
        domain = base + 1 + next(_domain_offsets) % DOMAIN_BLOCK
        if domain != MAKEFILE_DEFAULT_DOMAIN and not live_processes(f"ROS_DOMAIN_ID={domain}"):
            return domain
    raise RuntimeError(f"every ROS domain id of the test block {base + 1}..{base + DOMAIN_BLOCK} has a "
                       "live process on it (left from earlier tests?): stop them, or raise "
                       "conftest.DOMAIN_BLOCK (and say so in docs/testing.md)")


@pytest.fixture
def ros_domain() -> int:
    """This test's own ROS domain id (see :func:`new_domain_id`)."""
    return new_domain_id()


def start_node(module: str, *params: str, env: dict, log) -> subprocess.Popen:
    """One node started alone: ``python -m module --ros-args -p name:=value ...`` (``params`` are
    the ``name:=value`` strings), output to the open file ``log``, no stdin."""
    cmd = [sys.executable, "-m", module, "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def ros_env(domain: int, log_dir=None, **extra) -> dict:
    """The environment for a node subprocess on ``domain``: a copy of this process's, never
    this process's own (``os.environ`` stays as it was)."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    if log_dir is not None:
        os.makedirs(str(log_dir), exist_ok=True)
        env["ROS_LOG_DIR"] = str(log_dir)
    env.update({k: str(v) for k, v in extra.items()})
    return env


def _start_time(pid: int):
    """Field 22 of /proc/PID/stat (start time in clock ticks): a pid and its start time name
    one process, even after the pid is reused."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return int(f.read().rsplit(b")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def started_by(pid: int, domain: int) -> list:
    """Live processes that our child ``pid`` (a dispatcher) started through dispatcher.Child
    (their environment holds MRTA_PARENT_PID=pid) on our own ``domain``: only processes this
    test started, found even after being re-parented (the nodes run in their own sessions)."""
    mine = live_processes(f"MRTA_PARENT_PID={pid}")
    on_domain = set(live_processes(f"ROS_DOMAIN_ID={domain}"))
    return [p for p in mine if p in on_domain]


class OwnProcesses:
    """The processes a test started (directly, or through its dispatcher child): recorded by
    pid and start time, so teardown signals exactly those and never a process whose pid was
    reused, nor anybody else's process."""

    def __init__(self):
        self._known = {}

    def add(self, *pids) -> None:
        for pid in pids:
            t = _start_time(pid)
            if t is not None:
                self._known.setdefault(pid, t)

    def track_children_of(self, pid: int, domain: int) -> list:
        found = started_by(pid, domain)
        self.add(*found)
        return found

    def alive(self) -> list:
        return [p for p, t in self._known.items() if _start_time(p) == t and live_processes_state(p) != b"Z"]

    def kill_all(self) -> list:
        """SIGKILL every recorded process still alive; returns their pids."""
        killed = []
        for pid in self.alive():
            try:
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            except OSError:
                pass
        return killed


def live_processes_state(pid: int):
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return None


def wait_for(cond, limit_s: float, what: str, poll_s: float = 0.05, check=None):
    """Wait until ``cond()`` is true. ``limit_s`` [s wall] only ends a hung test: it is not an
    assertion about speed, so make it generous. ``check()`` runs each round (e.g. asserting
    a child is still alive) to fail early with its message."""
    import time

    end = time.monotonic() + limit_s
    while True:
        if cond():
            return
        if check is not None:
            check()
        if time.monotonic() > end:
            pytest.fail(f"hung: {what} (gave up after {limit_s:.0f} s)")
        time.sleep(poll_s)


# Under mutation testing (mutmut runs the tests from its copy in mutants/, see make mutation)
# every hypothesis test draws a fifth of its examples (at least 8): a surviving mutant runs
# every covering test, and the full counts would make a run take hours on 2 cores. The normal
# suite is unchanged.
UNDER_MUTATION = os.path.basename(REPO) == "mutants"



def two_task_observation(behind):
    """The hand-made state of test_buf_obs / test_next_obs: two real LA tasks padded to L = 3
    (slot 2 repeats slot 0), two robots, ``behind`` tasks behind the LA.

    A (slot 0): origin (0, 0) -> destination (0, 2); B (slot 1): (3, 4) -> (3, 0);
    robots free at (0, 1) (at t 8, now 10) and (3, 0) (at t 15); floor 12 x 12 m; v 1, a 1, so
    robot 0 has the earliest pick-up of both tasks (A: 10 + 2 vs 15 + 4; B: 10 + 5.24 vs 15 + 5).
    """
    from mrta_ros.core.config import ModelConfig
    from mrta_ros.core.env import build_observation

    return build_observation(now=10.0, cfg=ModelConfig().replace(la_length=3), floor=(12, 12), la_tasks=[4, 7],
                             origin=[[0, 0], [3, 4]], dest=[[0, 2], [3, 0]], la_entry=[2.0, 6.0],
                             near_dock_m=[1.0, 2.0], free_pos=[[0, 1], [3, 0]], free_time=[8.0, 15.0],
                             free_soc=[1.0, 1.0], n_pending=[0, 0], failed=[False, False],
                             idle=[True, False], v_max=[1.0, 1.0], a_max=[1.0, 1.0], behind=behind)


def assert_same_decisions(nets, wide_nets, spec, wide_spec, scenario) -> list:
    """Run one greedy episode of ``scenario`` with ``nets`` (planner, executor) on ``spec``'s
    inputs and assert that ``wide_nets`` on ``wide_spec``'s inputs give the same logits at every
    decision (a checkpoint widened to a new layout decides exactly as before); returns the
    wide planner inputs of each epoch."""
    import numpy as np

    from mrta_ros.core.config import ModelConfig
    from mrta_ros.core.env import DispatchEnv
    from mrta_ros.core.rl.features import executor_inputs, planner_inputs
    from mrta_ros.core.rl.networks import NumpyNet

    env = DispatchEnv(scenario, ModelConfig())
    obs = env.reset()
    old = [NumpyNet(n) for n in nets]
    new = [NumpyNet(n) for n in wide_nets]
    seen = []
    while obs is not None:
        pn = planner_inputs(obs, wide_spec)
        seen.append(pn)
        a = old[0].logits_value(planner_inputs(obs, spec).as_dict())
        np.testing.assert_array_equal(a[0], new[0].logits_value(pn.as_dict())[0])
        slot = int(np.argmax(a[0]))
        a = old[1].logits_value(executor_inputs(obs, slot, spec).as_dict())
        np.testing.assert_array_equal(a[0], new[1].logits_value(executor_inputs(obs, slot, wide_spec).as_dict())[0])
        obs, _, _ = env.step(slot, int(np.argmax(a[0])))
    return seen

def widen_and_check(wide_spec, *, net_seed: int, dist: str, scenario_seed: int):
    """Fresh ``rel`` networks (seed ``net_seed``) widened to ``wide_spec.layout``: checks the widened
    input sizes and, over one greedy episode (50 tasks, 4 robots), that they decide exactly as the
    originals (:func:`assert_same_decisions`). Returns (seen wide planner inputs, (planner,
    executor), (wide planner, wide executor), the returned spec, the scenario)."""
    from mrta_ros.core.rl.features import FeatureSpec
    from mrta_ros.core.rl.networks import build_networks
    from mrta_ros.core.rl.train import widen_networks
    from mrta_ros.core.scenario import generate_scenario

    rel = FeatureSpec(layout="rel", time_scale_s=wide_spec.time_scale_s)
    planner, executor = build_networks(rel, seed=net_seed)
    p2, e2, spec = widen_networks(planner, executor, rel, wide_spec.layout)
    assert spec.layout == wide_spec.layout and p2.arch["task_dim"] == wide_spec.task_dim
    assert e2.arch["robot_dim"] == wide_spec.executor_robot_dim
    sc = generate_scenario(dist=dist, n_tasks=50, n_robots=4, seed=scenario_seed)
    seen = assert_same_decisions((planner, executor), (p2, e2), rel, wide_spec, sc)
    return seen, (planner, executor), (p2, e2), spec, sc


def pytest_collection_modifyitems(config, items):
    if not UNDER_MUTATION:
        return
    from hypothesis import settings

    for item in items:
        fn = getattr(item, "obj", None)
        current = getattr(fn, "_hypothesis_internal_use_settings", None)
        if current is not None and current.max_examples > 8:
            fn._hypothesis_internal_use_settings = settings(current, max_examples=max(8, current.max_examples // 5))
