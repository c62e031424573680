"""Fault tolerance of the graph: robot failures, a changing fleet, cancellation, node crashes.

First without DDS: the task_buffer's and fleet_sim's protocol state machines
(``BufferSession`` / ``SimSession``) in one process, every record through the
wire codec, with crashes simulated by replacing a session (a fresh simulator, or
a task buffer rebuilt from its sqlite store). Then the real node processes over
DDS (each test on a domain of its own, conftest.new_domain_id): ``dispatcher --lockstep --inject`` equals
``mrta evaluate --motion lqr_apf --inject``, and SIGKILLing each node in turn in
the middle of an episode loses no task and delivers none twice.
"""
import collections
import copy
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import OwnProcesses, delivered_in_store, node_children, ros_env, wait_for

from mrta_msgs_py.records import decode, encode, robot_rows
from mrta_ros.core.config import ModelConfig, load_model_config
from mrta_ros.core.env import DispatchEnv, parse_faults
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.registry import make_policy
from mrta_ros.core.scenario import generate_scenario, load_scenario
from mrta_ros.protocol.buffer_session import BufferSession
from mrta_ros.protocol.codec import observation_from_lookahead
from mrta_ros.protocol.delta import LookaheadDecoder
from mrta_ros.protocol.remote_fleet import RemoteFleet
from mrta_ros.protocol.store import TaskStore, persist_outputs
from sim_node.fleet import SimFleet
from sim_node.session import SimSession

PY = sys.executable
REPLY_KINDS = ("lookahead", "assignment", "fleet_command", "step_done")


def wire(kind, rec):
    return decode(kind, encode(kind, rec))


class Graph:
    """The graph's message loop in one process (policy in place of planner + executor).

    ``run(hook)``: ``hook(graph, step, kind, record)`` is called before each message and may
    return "sim" (the simulator dies and a fresh one starts), "buffer" (the task buffer
    dies and is rebuilt from its store) or None; the message in flight to a dead node
    is lost, as over DDS. ``graph.send(outputs)`` injects a node's outputs. When nothing
    moves, the buffer repeats its last unanswered outputs (its retry timer).
    """

    def __init__(self, sc, policy, cfg, *, faults=(), store=None):
        self.sc, self.cfg = sc, cfg
        self.policy = make_policy(policy)
        self.policy_name = policy
        self.store = store
        self.written = {}
        self.sim = self._new_sim()
        env = DispatchEnv(copy.deepcopy(sc), cfg, fleet=RemoteFleet, faults=list(faults))
        self.buf = BufferSession(env, lockstep=True)
        if store is not None:
            s = env.scenario
            store.add_tasks(zip(s.task_ids, s.task_origin.tolist(), s.task_dest.tolist(), s.task_arrival.tolist(),
                                strict=True), replayed=True)
        self.errors, self.events, self.summary = [], [], None
        self.last_replies = []
        self.decoder = LookaheadDecoder()
        self.q = collections.deque()
        self.buffer_restarts = 0

    def _new_sim(self):
        sc = copy.deepcopy(self.sc)
        return SimSession(SimFleet(sc, self.cfg), sc.robot_ids, sc.task_ids, lockstep=True)

    def send(self, out):
        """Outputs of the task buffer: persisted first (as the node does), then queued."""
        out = [o for o in out if o[0] != "log"]
        if self.store is not None and out:
            persist_outputs(self.store, self.buf, out, self.written)
        replies = [o for o in out if o[0] in REPLY_KINDS]
        if replies:
            self.last_replies = replies
        self.q.extend(out)

    def _sim(self, fn, rec):
        try:
            state = fn(rec)
        except (ValueError, KeyError) as exc:  # the node publishes an error and its state
            self.errors.append(str(exc))
            state = self.sim.state()
        if state is not None:
            self.q.append(("fleet_state", state))

    def run(self, hook=lambda g, step, kind, rec: None, max_steps=200_000):
        self.send(self.buf.sync_request())
        idle = 0
        for step in range(max_steps):
            if not self.q:
                if self.summary is not None or idle > 50:
                    break
                idle += 1  # the node repeats a lookahead as a keyframe (protocol.delta)
                self.q.extend(("lookahead", self.buf.lookahead_keyframe())
                              if k == "lookahead" and self.buf.open_epoch is not None else (k, r)
                              for k, r in self.last_replies)
                continue
            kind, rec = self.q.popleft()
            rec = wire(kind, rec)
            what = hook(self, step, kind, rec)
            if what == "sim" and kind in ("step_done", "assignment", "fleet_command"):
                self.sim = self._new_sim()
                continue  # lost with the dead process
            if what == "buffer" and kind in ("fleet_state", "selection", "lookahead"):
                self._restart_buffer()
                continue
            if kind == "fleet_state":
                self.send(self.buf.on_fleet_state(rec))
            elif kind == "step_done":
                self._sim(self.sim.on_step, rec)
            elif kind == "assignment":
                self._sim(self.sim.on_assignment, rec)
            elif kind == "fleet_command":
                self._sim(self.sim.on_command, rec)
            elif kind == "lookahead":
                table = self.decoder.apply(rec)  # as the planner / executor nodes decode it
                if table is None:
                    continue  # a delta without its base: wait for the repeat (a keyframe)
                obs = observation_from_lookahead(rec, self.cfg, table)
                slot = self.policy.choose_task(obs)
                robot = self.policy.choose_robot(obs, slot)
                self.q.append(("selection", {"epoch": rec["epoch"], "slot": slot,
                                             "task_id": rec["tasks"][int(obs.la_tasks[slot])]["id"],
                                             "robot_id": table.ids[robot], "policy": self.policy_name}))
            elif kind == "selection":
                self.send(self.buf.on_selection(rec))
            elif kind == "summary":
                if rec.get("final"):
                    self.summary = rec
            elif kind == "error":
                self.errors.append(rec["reason"])
            elif kind == "task_event":
                self.events.append(rec)
        return self.summary

    def _restart_buffer(self):
        """A new task buffer: resync with the simulator, rebuild from the store, go on."""
        self.buffer_restarts += 1
        rec = wire("fleet_state", self.sim.on_step({"stamp": 0.0, "node": "task_buffer", "epoch": 0,
                                                     "resync": True}))
        self.buf, out = BufferSession.resume(rec, self.store.tasks(), self.store.all_meta(), self.cfg,
                                             lockstep=True)
        self.written = {}
        self.send(out)
        self.send(self.buf.turn())


def delivered_once(store, accepted):
    """Per the store's events: every accepted, uncancelled task delivered exactly once."""
    counts = collections.Counter(e["task_id"] for e in store.events("delivered"))
    cancelled = {t["id"] for t in store.tasks() if t["state"] == "cancelled"}
    live = set(accepted) - cancelled
    assert {t: counts[t] for t in live if counts[t] != 1} == {}
    assert not (set(counts) - live)
    assert all(t["state"] == "delivered" for t in store.tasks() if t["id"] in live)
    return len(live)


@pytest.fixture(scope="module")
def sc60():
    return generate_scenario(dist="gaussian", n_tasks=60, n_robots=5, seed=8)


SPEC = "fail:r1@590,add:r5@600,remove:r2@620,recover:r1@700,cancel:t50@610,fail:r9@650,cancel:zz@10"


def test_injected_faults_in_the_loop_equal_offline(sc60):
    cfg = ModelConfig()
    offline = run_episode(copy.deepcopy(sc60), make_policy("bfo"), cfg,
                          env=DispatchEnv(copy.deepcopy(sc60), cfg, motion="lqr_apf", faults=parse_faults(SPEC)))
    g = Graph(sc60, "bfo", cfg, faults=parse_faults(SPEC))
    summary = g.run()
    assert summary is not None and summary["final"]
    assert [tuple(a) for a in summary["assignments"]] == [tuple(a) for a in offline["assignments"]]
    for key in ("cost", "trto", "ttgt", "delivered", "makespan", "charges", "distance", "failed_robots",
                "reassigned", "cancelled", "rejected_inputs"):
        assert summary[key] == offline[key], key
    assert offline["failed_robots"] == 1 and offline["reassigned"] >= 1 and offline["rejected_inputs"] == 2
    assert any("unknown robot 'r9'" in e for e in g.errors) and any("unknown task 'zz'" in e for e in g.errors)
    assert {"task_id": "zz", "event": "rejected"}.items() <= next(e for e in g.events if e["task_id"] == "zz").items()
    assert [e["detail"] for e in g.events if e["event"] == "cancelled"] == ["dropped"]
    assert any(r == "r5" for _, r, _ in summary["assignments"])


def test_cancel_outcomes_through_the_buffer():
    """waiting -> dropped; committed unstarted -> withdrawn; under way -> stopped; delivered /
    unknown -> rejected with an error record and a rejected event; each is a life-cycle event."""
    sc = generate_scenario(dist="gaussian", n_tasks=30, n_robots=2, seed=3)
    cfg = ModelConfig()
    g = Graph(sc, "fifo", cfg)
    picks = {}

    def hook(g, step, kind, rec):
        b = g.buf
        if picks or kind != "fleet_state" or not b.waiting_state:
            return None  # cancel just before the buffer takes a state: applied at that state's time
        env, f, robots = b.env, b.fleet, robot_rows(rec)
        delivered = [env.scenario.task_ids[i] for i in np.flatnonzero(np.isfinite(f.delivery_time))]
        under_way = [r["task_id"] for r in robots if "task_id" in r]
        queued = [t for r in robots for t in r["queued"]]
        waiting = [env.scenario.task_ids[i] for i in env.buffer]
        if not (delivered and under_way and queued and waiting):
            return None
        # queued before under way: cancelling a robot's task under way starts its queued one
        picks.update(waiting=waiting[-1], queued=queued[0], under_way=under_way[0], delivered=delivered[0],
                     unknown="nope")
        for tid in picks.values():
            g.send(b.on_cancel(wire("cancel", {"task_id": tid})))
        return None

    s = g.run(hook)
    assert picks, "no moment with a delivered, an under-way, a queued and a waiting task"
    got = {e["task_id"]: e for e in g.events if e["event"] in ("cancelled", "rejected")}
    assert got["nope"]["event"] == "rejected" and "unknown task" in got["nope"]["detail"]
    assert got[picks["delivered"]]["event"] == "rejected" and "delivered" in got[picks["delivered"]]["detail"]
    assert any("unknown task 'nope'" in e for e in g.errors)
    assert got[picks["under_way"]]["detail"] == "stopped"
    assert got[picks["queued"]]["detail"] == "withdrawn"
    assert got[picks["waiting"]]["detail"] == "dropped"
    assert s["cancelled"] == 3 and s["delivered"] == sc.n_tasks - 3 and s["rejected_inputs"] == 2
    delivered = collections.Counter(e["task_id"] for e in g.events if e["event"] == "delivered")
    assert all(c == 1 for c in delivered.values()) and len(delivered) == sc.n_tasks - 3
    assert not (set(delivered) & {picks["under_way"], picks["queued"], picks["waiting"]})


def test_fleet_commands_from_an_operator_apply_as_faults():
    """fail / add / recover requested on /mrta/fleet_commands (no seq) apply like --inject; a
    command for an unknown robot and a buffer-only command are rejected with a reason."""
    sc = generate_scenario(dist="gaussian", n_tasks=30, n_robots=3, seed=4)
    g = Graph(sc, "bfo", ModelConfig())
    sent = []

    def hook(g, step, kind, rec):
        b = g.buf
        if not sent and b.env.now >= 100:
            sent.append(b.env.now)
            for cmd in ({"command": "fail", "robot_id": "r0"}, {"command": "add", "robot_id": "r7", "x": 5.0, "y": 5.0},
                        {"command": "recover", "robot_id": "r0", "stamp": b.env.now + 50},
                        {"command": "fail", "robot_id": "ghost"}, {"command": "charge", "robot_id": "r1"}):
                g.send(b.on_command(wire("fleet_command", cmd)))
        return None

    s = g.run(hook)
    assert sent and s["final"] and s["delivered"] == 30
    assert s["failed_robots"] == 1 and s["rejected_inputs"] == 2
    assert any("unknown robot 'ghost'" in e for e in g.errors)
    assert any("task buffer only" in e for e in g.errors)
    assert any(r == "r7" for _, r, _ in s["assignments"])
    t0 = sent[0]
    assert not any(r == "r0" and t0 <= c < t0 + 50 for _, r, c in s["assignments"])


def test_remove_command_from_an_operator():
    """remove requested on /mrta/fleet_commands (during an open epoch here): the robot
    finishes its task under way, takes nothing new, its unstarted work goes to others; every
    task is still delivered once; a second remove of it is refused with a reason."""
    sc = generate_scenario(dist="gaussian", n_tasks=30, n_robots=3, seed=4)
    g = Graph(sc, "bfo", ModelConfig())
    sent = []

    def hook(g, step, kind, rec):
        b = g.buf
        if not sent and b.env.now >= 560:
            sent.append(b.env.now)
            for cmd in ({"command": "remove", "robot_id": "r1"}, {"command": "remove", "robot_id": "r1"}):
                g.send(b.on_command(wire("fleet_command", cmd)))
        return None

    s = g.run(hook)
    assert sent and s["final"] and s["delivered"] == 30 and s["rejected_inputs"] == 1
    # applied at the buffer's next turn: a decision already in flight at that instant may
    # still go to r1 (then it is its task under way, which it finishes), nothing after it
    t0 = sent[0]
    removed = [e for e in g.buf.env.events if e[1] == "removed"]
    assert [(e[0], e[3]) for e in removed] == [(t0, "r1")]
    assert not any(r == "r1" and c > t0 for _, r, c in s["assignments"])
    assert any(r == "r1" and c < t0 for _, r, c in s["assignments"])
    assert any("has been removed" in e for e in g.errors)
    delivered = collections.Counter(e["task_id"] for e in g.events if e["event"] == "delivered")
    assert sorted(delivered) == sorted(sc.task_ids) and set(delivered.values()) == {1}


PLAN40 = "fail:r1@150,recover:r1@260,cancel:t33@200"


@pytest.fixture(scope="module")
def sc40():
    return generate_scenario(dist="gaussian", n_tasks=40, n_robots=4, seed=5)


def _mid_episode(g, n_delivered):
    """At least ``n_delivered`` tasks delivered and at least two in the fleet's hands."""
    env, f = g.buf.env, g.buf.fleet
    delivered = np.isfinite(f.delivery_time)
    held = (env.robot_of >= 0) & ~delivered & ~env.cancelled
    return int(delivered.sum()) >= n_delivered and int(held.sum()) >= 2


@pytest.mark.parametrize("n_delivered", [2, 15, 30])
def test_simulator_restart_loses_nothing_and_delivers_nothing_twice(tmp_path, sc40, n_delivered):
    store = TaskStore(str(tmp_path / "store.sqlite"))
    g = Graph(sc40, "bfo", ModelConfig(), store=store, faults=parse_faults(PLAN40))
    crashed = []

    def hook(g, step, kind, rec):
        if not crashed and kind in ("step_done", "assignment", "fleet_command") and _mid_episode(g, n_delivered):
            crashed.append(kind)
            return "sim"
        return None

    summary = g.run(hook)
    assert crashed and summary is not None and summary["final"], g.errors[-5:]
    assert g.buf.restarts_seen == 1
    assert any(e["event"] == "reassigned" for e in g.events)  # what the dead simulator held came back
    assert delivered_once(store, sc40.task_ids) == 39  # t33 cancelled
    assert summary["delivered"] == 39


@pytest.mark.parametrize("n_delivered", [2, 15, 30])
def test_task_buffer_restart_from_its_store(tmp_path, sc40, n_delivered):
    store = TaskStore(str(tmp_path / "store.sqlite"))
    g = Graph(sc40, "bfo", ModelConfig(), store=store, faults=parse_faults(PLAN40))
    summary = g.run(lambda g, step, kind, rec: "buffer" if not g.buffer_restarts and _mid_episode(g, n_delivered)
                    else None)
    assert g.buffer_restarts == 1 and summary is not None and summary["final"], g.errors[-5:]
    assert delivered_once(store, sc40.task_ids) == 39  # t33 cancelled, once, before or after the crash
    assert sum(1 for t in store.tasks() if t["state"] == "cancelled") == 1


# --- the real graph over DDS ---------------------------------------------------------------------
# subprocess timeouts below only end a hung run; no --timeout-s: how fast a run goes is not asserted
HUNG_S = 900


def _dispatcher(tmp_path, scenario, *extra, policy="bfo"):
    summary_file = tmp_path / "summary.json"
    cmd = [PY, "-m", "mrta_ros.launch.dispatcher", "--scenario", scenario, "--policy", policy, "--lockstep",
           "--json", "--summary-file", str(summary_file), *extra]
    return cmd, summary_file


@pytest.mark.ros
def test_dispatcher_inject_equals_offline(tmp_path, sc60, ros_domain):
    """dispatcher --lockstep --inject X: the same assignments and cost as the offline
    evaluator with --motion lqr_apf --inject X (the fault figures included)."""
    path = str(tmp_path / "s60.json")
    sc60.save(path)
    cfg = load_model_config()
    offline = run_episode(load_scenario(path), make_policy("bfo"), cfg,
                          env=DispatchEnv(load_scenario(path), cfg, motion="lqr_apf", faults=parse_faults(SPEC)))
    cmd, summary_file = _dispatcher(tmp_path, path, "--inject", SPEC)
    proc = subprocess.run(cmd, env=ros_env(ros_domain, tmp_path / "roslog"), capture_output=True, text=True,
                          timeout=HUNG_S)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    full = json.loads(summary_file.read_text())
    assert [tuple(a) for a in full["assignments"]] == [tuple(a) for a in offline["assignments"]]
    for key in ("cost", "trto", "ttgt", "delivered", "makespan", "distance", "failed_robots", "reassigned",
                "cancelled", "rejected_inputs"):
        assert last[key] == offline[key], key
    assert last["restarts"] == 0 and last["robots"] == 6
    # the rejection is logged by the task_buffer (its log is in the dispatcher's log dir); the
    # dispatcher's own echo of /mrta/errors may miss it if the run outpaces its discovery
    logs = "".join(p.read_text(errors="replace") for p in (tmp_path / "roslog").rglob("*.log"))
    assert "unknown robot 'r9'" in logs + proc.stderr


@pytest.mark.slow
@pytest.mark.ros
def test_sigkill_each_node_mid_episode_loses_no_task_and_delivers_none_twice(tmp_path, sc40, ros_domain):
    """SIGKILL task_buffer, planner, executor and fleet_sim in turn during a lockstep episode
    (40 tasks, 4 robots): the dispatcher logs and restarts each (restarts = 4) and, per the
    buffer's store, every accepted task is delivered exactly once.

    No race with the episode: in lockstep nothing moves without the simulator, so when the
    store shows the next kill's number of deliveries the test freezes fleet_sim (SIGSTOP),
    checks the episode is still open, kills the node, waits for the dispatcher to start a
    new one and only then lets the simulator go on (SIGCONT)."""
    path = str(tmp_path / "s40.json")
    sc40.save(path)
    store = str(tmp_path / "store.sqlite")
    cmd, summary_file = _dispatcher(tmp_path, path, "--store", store, "--inject", "cancel:t33@200")
    own = OwnProcesses()
    proc = subprocess.Popen(cmd, env=ros_env(ros_domain, tmp_path / "roslog"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    own.add(proc.pid)
    plan = [("task_buffer", 4), ("planner", 12), ("executor", 20), ("fleet_sim", 28)]
    killed = []

    def alive():
        if proc.poll() is not None:
            pytest.fail(f"the dispatcher ended early ({proc.returncode}) after kills {killed}")

    def children():
        kids = node_children(proc.pid)
        own.add(*kids.values())
        return kids

    try:
        for name, at in plan:
            wait_for(lambda at=at: delivered_in_store(store) >= at and "fleet_sim" in children(), HUNG_S,
                     f"{at} deliveries before killing {name}", poll_s=0.005, check=alive)
            sim = children()["fleet_sim"]
            os.kill(sim, signal.SIGSTOP)
            try:
                n = delivered_in_store(store)
                assert n < 39, f"the episode was over ({n} delivered) before {name} was killed"
                victim = children()[name]
                os.kill(victim, signal.SIGKILL)
                killed.append((name, n))
                if name != "fleet_sim":  # a new one is started (the simulator's is seen after SIGCONT)
                    wait_for(lambda name=name, victim=victim: children().get(name) not in (None, victim), HUNG_S,
                             f"the dispatcher restarting {name}", check=alive)
            finally:
                if name != "fleet_sim":
                    os.kill(sim, signal.SIGCONT)
        out, err = proc.communicate(timeout=HUNG_S)
    finally:
        hung = proc.poll() is None
        own.kill_all()  # the test's own processes only: the dispatcher and the nodes it started
        if hung:
            proc.communicate()
    assert [k for k, _ in killed] == ["task_buffer", "planner", "executor", "fleet_sim"], (killed, err[-3000:])
    assert proc.returncode == 0, out[-2000:] + err[-4000:]
    last = json.loads(out.strip().splitlines()[-1])
    for name in ("task_buffer", "planner", "executor", "fleet_sim"):
        assert f"node {name} died with exit code -9; restarting it" in err, name
    assert last["restarts"] == 4
    st = TaskStore(store)
    assert delivered_once(st, sc40.task_ids) == 39  # t33 cancelled
    assert len(st.tasks()) == 40


@pytest.mark.slow
@pytest.mark.ros
def test_sigkill_of_the_composed_process_loses_no_task_and_delivers_none_twice(tmp_path, sc40, ros_domain):
    """--compose: SIGKILL the one process of task_buffer + planner + executor mid-episode; the
    dispatcher restarts it as a whole (restarts = 3: its three nodes), the buffer resumes from its
    store, and every accepted task is delivered exactly once (the composed mode's side of the
    isolation trade). As above, the simulator is frozen (SIGSTOP) while the kill lands, so it lands mid-episode."""
    path = str(tmp_path / "s40.json")
    sc40.save(path)
    store = str(tmp_path / "store.sqlite")
    cmd, _ = _dispatcher(tmp_path, path, "--compose", "--store", store)
    own = OwnProcesses()
    proc = subprocess.Popen(cmd, env=ros_env(ros_domain, tmp_path / "roslog"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    own.add(proc.pid)
    killed = None

    def alive():
        if proc.poll() is not None:
            pytest.fail(f"the dispatcher ended early ({proc.returncode})")

    def children():
        kids = node_children(proc.pid)
        own.add(*kids.values())
        assert not {"task_buffer", "planner", "executor"} & set(kids), kids
        return kids

    try:
        wait_for(lambda: delivered_in_store(store) >= 12 and {"composed", "fleet_sim"} <= set(children()), HUNG_S,
                 "12 deliveries before killing the composed process", poll_s=0.005, check=alive)
        sim = children()["fleet_sim"]
        os.kill(sim, signal.SIGSTOP)
        try:
            killed = delivered_in_store(store)
            assert killed < 40, f"the episode was over ({killed} delivered) before the kill"
            victim = children()["composed"]
            os.kill(victim, signal.SIGKILL)
            wait_for(lambda: children().get("composed") not in (None, victim), HUNG_S,
                     "the dispatcher restarting the composed process", check=alive)
        finally:
            os.kill(sim, signal.SIGCONT)
        out, err = proc.communicate(timeout=HUNG_S)
    finally:
        hung = proc.poll() is None
        own.kill_all()
        if hung:
            proc.communicate()
    assert proc.returncode == 0, out[-2000:] + err[-4000:]
    assert "node composed died with exit code -9; restarting it" in err
    # restarts counts nodes (the task buffer's one figure): the process held three, all restarted
    assert json.loads(out.strip().splitlines()[-1])["restarts"] == 3
    st = TaskStore(store)
    assert delivered_once(st, sc40.task_ids) == 40


@pytest.mark.ros
def test_truncated_checkpoint_falls_back_to_bfo_and_says_so(tmp_path, ros_domain):
    """planner and executor given a truncated checkpoint refuse it with a clear error, use
    fallback_policy (bfo) and the run equals the offline bfo run."""
    from mrta_ros.core.rl.agent import resolve_checkpoint

    good = resolve_checkpoint("mrtagent", None)
    data = open(good, "rb").read()
    bad = tmp_path / "truncated.pt"
    bad.write_bytes(data[: len(data) // 2])
    path = str(tmp_path / "s20.json")
    sc = generate_scenario(dist="gaussian", n_tasks=20, n_robots=3, seed=2)
    sc.save(path)
    offline = run_episode(load_scenario(path), make_policy("bfo"), load_model_config(), motion="lqr_apf")
    cmd, summary_file = _dispatcher(tmp_path, path, "--checkpoint", str(bad), policy="mrtagent")
    env = ros_env(ros_domain, tmp_path / "roslog")
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=HUNG_S)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    full = json.loads(summary_file.read_text())
    assert full["policy"] == "bfo"
    assert [tuple(a) for a in full["assignments"]] == [tuple(a) for a in offline["assignments"]]
    logs = [os.path.join(r, f) for r, _, fs in os.walk(env["ROS_LOG_DIR"]) for f in fs
            if f in ("planner.log", "executor.log")]
    assert len(logs) == 2
    for log in logs:
        text = open(log, encoding="utf-8", errors="replace").read()
        assert "cannot load policy 'mrtagent'" in text and "truncated" in text, log
        assert "using fallback_policy 'bfo' instead" in text, log


def test_shm_cleaner_removes_only_files_no_live_process_holds(tmp_path):
    """Without the fastdds tool: stale /dev/shm/fastrtps_* files go, held or fresh ones stay."""
    from mrta_ros.launch.dispatcher import _clean_shm_by_proc

    stale, held, fresh, other = (tmp_path / n for n in ("fastrtps_dead", "fastrtps_held", "fastrtps_new", "keep"))
    for p in (stale, held, fresh, other):
        p.write_bytes(b"x")
    old = time.time() - 60
    for p in (stale, held, other):
        os.utime(p, (old, old))
    with open(held, "rb"):
        removed = _clean_shm_by_proc(str(tmp_path), min_age_s=10.0)
    assert removed == [str(stale)]
    assert held.exists() and fresh.exists() and other.exists() and not stale.exists()


@pytest.mark.slow
@pytest.mark.ros
def test_a_node_that_keeps_dying_is_given_up_on(tmp_path, ros_domain):
    """A damaged store makes the task_buffer exit at start-up every time: the dispatcher
    restarts it --max-restarts times, then fails with a clear error (not forever)."""
    path = str(tmp_path / "s10.json")
    generate_scenario(dist="gaussian", n_tasks=10, n_robots=2, seed=1).save(path)
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"not a database" * 200)
    cmd, _ = _dispatcher(tmp_path, path, "--store", str(junk), "--max-restarts", "2")
    proc = subprocess.run(cmd, env=ros_env(ros_domain, tmp_path / "roslog"), capture_output=True, text=True,
                          timeout=HUNG_S)
    assert proc.returncode == 1
    assert proc.stderr.count("node task_buffer died with exit code") == 2, proc.stderr[-3000:]
    assert "node task_buffer keeps dying (exit code" in proc.stderr and "already restarted 2 times" in proc.stderr
    assert "junk.sqlite" in proc.stderr  # the tail of its log names the cause
