"""dispatcher: brings the mrta_ros graph up as processes (what a launch file would do).

    mrta-dispatcher [--scenario FILE] [--policy {mrtagent,fifo,bfo,matching,plan}] [--checkpoint PATH]
                    [--record DIR] [--rtf X|max] [--lockstep] [--json] [--summary-file FILE]
                    [--model-config FILE] [--timeout-s S] [--expect-requests]
                    [--inject FAULTS] [--store FILE] [--max-restarts N] [--compose]

Starts fleet_sim, task_buffer, planner and executor (and, with ``--record``,
the recorder first, waiting until it subscribes), each as
``python -m <module> --ros-args --params-file config/<node>.yaml -p ...``,
forwarding the flags as parameters; with ``--compose`` task_buffer, planner and executor
are three nodes of one process on one executor (``mrta_ros.nodes.composed``). It then follows the run over ROS
(/mrta/metrics for the progress bar, /mrta/errors, /mrta/summary), prints the
summary table (``mrta_ros.reports.output.print_table``) and with ``--json`` one JSON
object as the last line of stdout: the keys of ``mrta evaluate --json`` plus
``latency_p50_ms`` / ``latency_p99_ms``.

``--inject fail:r3@400,recover:r3@700,add:r10@500,remove:r4@800,cancel:t7@300``
(``mrta_ros.core.env.parse_faults``, sim seconds) is the task_buffer's fault
plan: it orders the fleet to apply each fault at its time, so in lockstep the
run equals ``mrta evaluate --motion lqr_apf --inject ...``. The task_buffer
records every task and state change in ``--store`` (sqlite, default
``<log dir>/task_buffer.sqlite``) and resumes from it after a crash.

A child that dies early is logged with its exit code and the tail of its log
and restarted; one that dies more than
``--max-restarts`` times (default 3) is given up on and the run fails (exit
status 1). After a child dies, Fast DDS shared-memory files of dead processes
are cleaned (``fastdds shm clean``, or a /proc scan without the tool). At the
end, on Ctrl-C (SIGINT) and on SIGTERM or SIGHUP (``kill``, ``systemctl stop``,
``docker stop``, a closed terminal) every child gets SIGINT, then SIGTERM, then
SIGKILL (``stop_timeout_s`` each), the recorder only once the others have exited,
and the exit status is 128 + the signal's number (130 for Ctrl-C, 143 for SIGTERM). Every child also asks the kernel for
a SIGINT when the dispatcher dies (``process.die_with_parent``), so not even a
SIGKILLed dispatcher leaves nodes running. ROS_DOMAIN_ID is taken from the
environment (default 0, like ROS).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

from mrta_ros.core.config import ConfigError, config_dir, read_ros_parameters
from mrta_ros.core.scenario import default_scenario_path
from mrta_ros.nodes.composed import COMPOSABLE
from mrta_ros.reports.output import emit, print_table
from mrta_ros.runtime.process import EXECUTORS, PARENT_PID_ENV

POLICIES = ("mrtagent", "fifo", "bfo", "matching", "plan")
NODES = {  # name -> module
    "fleet_sim": "sim_node.node",
    "task_buffer": "mrta_ros.nodes.task_buffer",
    "planner": "mrta_ros.nodes.planner",
    "executor": "mrta_ros.nodes.executor",
}
JSON_DROP = ("assignments", "final", "lockstep")
FLEETS = ("sim", "nav2")
NAV2_NODES = {"fleet_adapter": "nav2_adapter.node"}  # with --fleet nav2 (docs/real_robots.md)


class DispatchError(RuntimeError):
    """The graph failed (a child died, or no answer in time)."""


class Terminated(Exception):
    """SIGTERM or SIGHUP reached the dispatcher: stop the graph as on Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_terminated(signum, frame):
    raise Terminated(signum)


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _set_handlers(signals, handler) -> None:
    if threading.current_thread() is threading.main_thread():  # else Python cannot, and the
        for sig in signals:  # embedding program owns the signals
            signal.signal(sig, handler)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mrta-dispatcher", description="Run the mrta_ros graph on a scenario.")
    p.add_argument("--scenario", default=None, help="scenario JSON (default: the embedded one)")
    p.add_argument("--policy", choices=POLICIES, default=None, help="default: config/dispatcher.yaml (mrtagent)")
    p.add_argument("--checkpoint", default="", help="learned policy checkpoint (default: shipped); plan: its options "
                                                         "KEY=VALUE,... (docs/planning.md)")
    p.add_argument("--record", default=None, metavar="DIR", help="record the run (MCAP) into DIR")
    p.add_argument("--rtf", default=None, help="real time factor X, or 'max' (real-time mode only)")
    p.add_argument("--lockstep", action="store_true", help="exact lockstep with the simulator")
    p.add_argument("--fleet", choices=FLEETS, default="sim",
                   help="sim: fleet_sim speaks the dispatch protocol; nav2: fleet_adapter drives "
                        "fleet_sim's Nav2 stand-in (<ns>/goal_pose, odom, battery_state), real time only")
    p.add_argument("--nav2-faults", default="", metavar="FAULTS",
                   help="--fleet nav2 test knobs for the stand-in robots, e.g. silent:r1@620,garbage:r2@640 "
                        "(sim seconds; sim_node/nav2_iface.py)")
    p.add_argument("--markers", action="store_true",
                   help="also start the markers node (/mrta/markers for RViz / Foxglove, docs/visualisation.md)")
    p.add_argument("--json", action="store_true", help="last stdout line: one JSON object")
    p.add_argument("--summary-file", default=None, help="write the full summary (with assignments) here")
    p.add_argument("--model-config", default="", help="model YAML (default: config/model.yaml)")
    p.add_argument("--expect-requests", action="store_true", help="keep serving task requests after the replay")
    p.add_argument("--executor", choices=EXECUTORS, default=None,
                   help="the nodes' rclpy executor (default: config/<node>.yaml, single_threaded; "
                        "events = rclpy's experimental EventsExecutor)")
    p.add_argument("--timeout-s", type=float, default=0.0, help="fail if the run takes longer [s wall]; 0 = none")
    p.add_argument("--inject", default="", metavar="FAULTS",
                   help="faults in sim seconds, e.g. fail:r3@400,recover:r3@700,add:r10@500,remove:r4@800,"
                        "cancel:t7@300 (the task_buffer applies them)")
    p.add_argument("--store", default="", metavar="FILE",
                   help="task_buffer's durable store (sqlite; default <log dir>/task_buffer.sqlite)")
    p.add_argument("--robot-namespaces", action="store_true",
                   help="also publish (and record) /<robot>/odom and /<robot>/battery_state, Nav2's layout")
    p.add_argument("--compose", action="store_true",
                   help="task_buffer, planner and executor as nodes of one process on one executor "
                        "(mrta_ros.nodes.composed); fleet_sim and the recorder stay separate processes")
    p.add_argument("--max-restarts", type=int, default=None,
                   help="restarts per node before giving up (default: config max_restarts, 3)")
    return p


def _ros_env() -> dict:
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", "0")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("ROS_LOG_DIR", os.path.join(tempfile.gettempdir(), "mrta_ros_log"))
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _resolve_policy(policy: str, checkpoint: str) -> tuple:
    """(policy, checkpoint, note): a learned policy without a loadable checkpoint -> bfo."""
    if policy != "mrtagent":
        return policy, checkpoint, ""
    try:
        from mrta_ros.core.rl.agent import resolve_checkpoint

        path = resolve_checkpoint(policy, checkpoint or None)
    except Exception as exc:  # noqa: BLE001 - any failure to find it means: fall back
        return "bfo", "", f"no mrtagent checkpoint ({exc}); falling back to bfo"
    if not os.path.isfile(path):
        return "bfo", "", f"no mrtagent checkpoint at {path}; falling back to bfo"
    return policy, path, ""


def _checkpoint_layout(policy: str, checkpoint: str) -> str:
    """The feature layout of the learned checkpoint the planner and executor will load for
    ``policy`` ("" for a policy that is not learned, or a file that does not load: the nodes
    report that and fall back)."""
    if not policy.startswith("mrtagent"):
        return ""
    from mrta_ros.core.rl.agent import resolve_checkpoint
    from mrta_ros.core.rl.checkpoint import load_checkpoint

    try:
        return load_checkpoint(resolve_checkpoint(policy, checkpoint or None))[2].layout
    except Exception:  # noqa: BLE001 - a file that does not load: the nodes report it and fall back
        return ""


def _needs_buffer(policy: str, checkpoint: str) -> bool:
    """Whether the planner and executor need the buffer behind the LA in each lookahead
    (task_buffer lookahead_buffer): the plan policy, and a learned checkpoint of a feature layout
    that reads it ("buf", "next", "nextt": observation extensions, docs/model.md)."""
    from mrta_ros.core.rl.features import BEHIND_LAYOUTS

    return policy == "plan" or _checkpoint_layout(policy, checkpoint) in BEHIND_LAYOUTS


def _behind_max(policy: str, checkpoint: str) -> int:
    """task_buffer lookahead_behind_max for this policy: how many tasks behind the LA its
    lookaheads need (``features.BEHIND_READ`` of a learned checkpoint's layout: the next 5 for
    "next" / "nextt"; 0 = the whole buffer for plan, "buf" and anything else)."""
    from mrta_ros.core.rl.features import BEHIND_READ

    return int(BEHIND_READ.get(_checkpoint_layout(policy, checkpoint), 0))


class Child:
    def __init__(self, name: str, cmd: list, env: dict, log_dir: str):
        self.name = name
        self.cmd, self.env = list(cmd), env
        self.restarts = 0
        self.log_path = os.path.join(log_dir, f"{name}.log")
        self.log = open(self.log_path, "wb")
        self.proc = self._spawn()

    def _spawn(self):
        env = dict(self.env, **{PARENT_PID_ENV: str(os.getpid())})  # process.die_with_parent
        return subprocess.Popen(self.cmd, env=env, stdout=self.log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)

    def restart(self) -> None:
        """Start the same command again (its log continues)."""
        self.restarts += 1
        self.log.write(f"\n--- restart {self.restarts} (previous exit code {self.proc.returncode}) ---\n".encode())
        self.log.flush()
        self.proc = self._spawn()

    def tail(self, n: int = 15) -> str:
        try:
            with open(self.log_path, "rb") as f:
                lines = f.read().decode("utf-8", "replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + line for line in lines[-n:])


def stop_children(children: list, timeout_s: float) -> bool:
    """SIGINT, then SIGTERM, then SIGKILL (``timeout_s`` each); closes the logs; returns True if
    one had to be killed. Also what tests and benchmarks use to stop the nodes they start."""
    killed = False
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [c for c in children if c.proc.poll() is None]
        if not alive:
            break
        for c in alive:
            try:
                c.proc.send_signal(sig)
            except ProcessLookupError:
                pass
        killed = killed or sig == signal.SIGKILL
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and any(c.proc.poll() is None for c in alive):
            time.sleep(0.05)
    for c in children:
        c.log.close()
    return killed


def _clean_shm() -> None:
    """Remove Fast DDS shared-memory files (/dev/shm/fastrtps_*) left by dead processes.

    ``fastdds shm clean`` when installed (it removes only segments no live process holds);
    otherwise :func:`_clean_shm_by_proc`."""
    tool = shutil.which("fastdds") or os.path.join(os.path.dirname(sys.executable), "fastdds")
    if os.path.exists(tool):
        try:
            subprocess.run([tool, "shm", "clean"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           timeout=30, check=False)
            return
        except (OSError, subprocess.SubprocessError):
            pass
    _clean_shm_by_proc()


def _clean_shm_by_proc(shm_dir: str = "/dev/shm", min_age_s: float = 10.0) -> list:
    """Delete ``fastrtps_*`` files in ``shm_dir`` that no live process maps or holds open
    (older than ``min_age_s``, so a file being created is never taken); returns them."""
    in_use = set()
    for pid in (d for d in os.listdir("/proc") if d.isdigit()):
        try:
            with open(f"/proc/{pid}/maps", encoding="utf-8", errors="replace") as f:
                in_use.update(line.split(None, 5)[-1].strip() for line in f if shm_dir in line)
            for fd in os.listdir(f"/proc/{pid}/fd"):
                try:
                    in_use.add(os.readlink(f"/proc/{pid}/fd/{fd}"))
                except OSError:
                    pass
        except OSError:
            continue
    removed = []
    now = time.time()
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return removed
    for name in names:
        path = os.path.join(shm_dir, name)
        if "fastrtps_" not in name or path in in_use:
            continue
        try:
            if now - os.stat(path).st_mtime >= min_age_s:
                os.unlink(path)
                removed.append(path)
        except OSError:
            pass
    return removed


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except (DispatchError, ConfigError) as exc:
        emit(f"mrta-dispatcher: error: {exc}", stream=sys.stderr)
        return 1


def _run(args) -> int:
    from mrta_ros.core.scenario import load_scenario

    cfg_dir = config_dir()
    own_path = os.path.join(cfg_dir, "dispatcher.yaml")
    own = read_ros_parameters(own_path) if os.path.isfile(own_path) else {}
    scenario = os.path.abspath(args.scenario or default_scenario_path())
    sc = load_scenario(scenario)
    policy, checkpoint, note = _resolve_policy(args.policy or own.get("policy", "mrtagent"), args.checkpoint)
    if note:
        emit(f"mrta-dispatcher: {note}", stream=sys.stderr)
    rtf = args.rtf if args.rtf is not None else str(own.get("rtf", 1.0))
    rtf = 0.0 if rtf == "max" else float(rtf)
    lockstep = bool(args.lockstep)
    nav2 = args.fleet == "nav2"
    if nav2 and (lockstep or rtf <= 0):
        raise DispatchError("--fleet nav2 runs in real time: use --rtf X (> 0), not --lockstep or 'max'")
    if args.nav2_faults:
        if not nav2:
            raise DispatchError("--nav2-faults needs --fleet nav2")
        from sim_node.nav2_iface import parse_nav2_faults

        try:
            parse_nav2_faults(args.nav2_faults)
        except ValueError as exc:
            raise DispatchError(f"--nav2-faults: {exc}") from None
    model_config = os.path.abspath(args.model_config) if args.model_config else ""
    if args.inject:
        from mrta_ros.core.env import parse_faults

        try:
            parse_faults(args.inject)
        except ValueError as exc:
            raise DispatchError(f"--inject: {exc}") from None
    max_restarts = int(args.max_restarts if args.max_restarts is not None else own.get("max_restarts", 3))
    env = _ros_env()
    log_dir = (os.path.join(args.record, "logs") if args.record
               else tempfile.mkdtemp(prefix="mrta_dispatch_",
                                     dir=env["ROS_LOG_DIR"] if os.path.isdir(env["ROS_LOG_DIR"]) else None))
    os.makedirs(log_dir, exist_ok=True)
    os.makedirs(env["ROS_LOG_DIR"], exist_ok=True)
    b = lambda v: "true" if v else "false"  # noqa: E731
    common = ["-p", f"model_config:={model_config}"] if model_config else []
    spun = ["-p", f"executor:={args.executor}"] if args.executor else []
    params = {
        "fleet_sim": ["-p", f"scenario:={scenario}", "-p", f"lockstep:={b(lockstep)}", "-p", f"rtf:={rtf}"]
                     + (["-p", "robot_namespaces:=true"] if args.robot_namespaces else [])
                     + (["-p", "wait_for_recorder:=true"] if args.record else []),
        "task_buffer": ["-p", f"scenario:={scenario}", "-p", f"lockstep:={b(lockstep)}",
                        "-p", f"expect_requests:={b(args.expect_requests)}",
                        "-p", f"lookahead_buffer:={b(_needs_buffer(policy, checkpoint))}",
                        "-p", f"lookahead_behind_max:={_behind_max(policy, checkpoint)}",
                        "-p", f"inject:='{args.inject}'",
                        "-p", f"fleet_node:={'fleet_adapter' if nav2 else 'fleet_sim'}",
                        "-p", f"store:={os.path.abspath(args.store or os.path.join(log_dir, 'task_buffer.sqlite'))}"]
                       + (["-p", "wait_for_recorder:=true"] if args.record else []),
        "fleet_adapter": ["-p", f"scenario:={scenario}", "-p", "use_sim_time:=true",
                          "-p", f"stale_s:={max(10.0, 5.0 * rtf)}",  # 5 s wall at high rtf
                          "-p", f"join_s:={max(60.0, 10.0 * rtf)}"],  # 10 s wall to discover a robot
        "markers": ["-p", f"scenario:={scenario}"],
        "planner": ["-p", f"policy:={policy}"] + (["-p", f"checkpoint:={checkpoint}"] if checkpoint else [])
                   + (["-p", "wait_for_recorder:=true"] if args.record else []),
        "executor": ["-p", f"policy:={policy}"] + (["-p", f"checkpoint:={checkpoint}"] if checkpoint else [])
                    + (["-p", "wait_for_recorder:=true"] if args.record else []),
    }

    def cmd(name, module):
        files = os.path.join(cfg_dir, f"{name}.yaml")
        extra = ["--params-file", files] if os.path.isfile(files) else []
        return ([sys.executable, "-m", module, "--ros-args"] + extra + common + params.get(name, [])
                + (spun if name != "recorder" else []))

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=["mrta-dispatcher"], signal_handler_options=SignalHandlerOptions.NO)
    node = _Monitor()
    children: list = []

    def stop_graph() -> bool:
        """Stop every child (SIGINT, SIGTERM, SIGKILL); if one had to be killed, clean its shm.
        A second Ctrl-C or SIGTERM is ignored from here on: it must not leave the children half
        stopped, and ``stop_children`` ends with SIGKILL anyway."""
        _set_handlers(STOP_SIGNALS, signal.SIG_IGN)
        timeout_s = float(own.get("stop_timeout_s", 10.0))
        # The recorder last: it must still be listening while the others publish their last records.
        killed = stop_children([c for c in children if c.name != "recorder"], timeout_s)
        killed = stop_children([c for c in children if c.name == "recorder"], timeout_s) or killed
        if killed:
            _clean_shm()
        return killed

    _set_handlers(STOP_SIGNALS[1:], _raise_terminated)
    try:
        if args.record:
            os.makedirs(args.record, exist_ok=True)
            robots = "[" + ",".join(sc.robot_ids) + "]"
            children.append(Child("recorder", [sys.executable, "-m", "mrta_ros.nodes.recorder", "--ros-args",
                                               "-p", f"output_dir:={os.path.abspath(args.record)}",
                                               "-p", f"robot_ids:={robots}"]
                                  + (["-p", "robot_namespaces:=true"] if args.robot_namespaces else []),
                                  env, log_dir))
            from mrta_msgs_py import topics  # rclpy: imported only when the graph starts

            node.wait_for(lambda: node.count_subscribers(topics.FLEET_STATE) >= 1, children,
                          float(own.get("recorder_wait_s", 15.0)), what="the recorder to subscribe")
        if nav2:
            params["fleet_sim"] += ["-p", "interface:=nav2", "-p", f"nav2_faults:='{args.nav2_faults}'"]
        graph = dict(NODES, **(NAV2_NODES if nav2 else {}))
        if args.markers:
            graph["markers"] = "mrta_ros.nodes.markers"
        for name, module in graph.items():
            if args.compose and name in COMPOSABLE:
                continue
            children.append(Child(name, cmd(name, module), env, log_dir))
        if args.compose:  # one process, each node with the ROS arguments its own process would get
            nodes = {name: cmd(name, NODES[name])[3:] for name in COMPOSABLE}
            children.append(Child("composed", [sys.executable, "-m", "mrta_ros.nodes.composed",
                                               "--nodes-json", json.dumps(nodes)], env, log_dir))
        summary = node.follow(children, n_tasks=sc.n_tasks, timeout_s=args.timeout_s,
                              startup_s=float(own.get("startup_timeout_s", 60.0)), max_restarts=max_restarts)
    except (KeyboardInterrupt, Terminated) as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        emit(f"interrupted ({signal.Signals(signum).name}): stopping the graph", stream=sys.stderr)
        stop_graph()
        return 128 + int(signum)
    except (ExternalShutdownException, DispatchError):
        stop_graph()
        raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if stop_graph():
        emit("mrta-dispatcher: a node had to be killed; cleaned Fast DDS shared memory", stream=sys.stderr)
    if args.summary_file:
        with open(args.summary_file, "w", encoding="utf-8") as f:
            json.dump(summary, f, sort_keys=True)
    row = {k: v for k, v in summary.items() if k not in JSON_DROP}
    row.setdefault("min_separation", float("nan"))
    print_table([row], [os.path.basename(scenario)], policy=row.get("policy", policy),
                motion=("nav2 stand-in, " if nav2 else "") + "lqr_apf"
                + (" (lockstep)" if lockstep else f" (real time, rtf {rtf or 'max'})"))
    emit(f"latency request/admission -> commit: p50 {row['latency_p50_ms']:.2f} ms, "
         f"p99 {row['latency_p99_ms']:.2f} ms; epoch round trip p50 {row.get('epoch_rtt_p50_ms', 0):.2f} ms")
    if args.json:
        row = {k: v for k, v in row.items() if not (isinstance(v, float) and v != v)}
        emit(json.dumps(row, sort_keys=True))
    return 0


def _make_monitor_class():
    from rclpy.node import Node
    from std_msgs.msg import String

    from mrta_msgs_py import topics
    from mrta_msgs_py.convert import metrics_values
    from mrta_msgs_py.records import WireError, decode

    class Monitor(Node):
        """Follows the run: summary, metrics (progress), errors."""

        def __init__(self):
            super().__init__("dispatcher")
            from mrta_ros.runtime.common import clock_in_callbacks, create_subscription, use_sim_time

            use_sim_time(self, wake=False)  # it reads no clock: /clock need not wake it (common.clock_in_callbacks)
            self.summary = None
            self.metrics = {}
            self.errors = []
            spec = topics.TOPICS
            create_subscription(self, String, topics.SUMMARY, self._on_summary, spec[topics.SUMMARY].qos)
            create_subscription(self, String, topics.ERRORS, self._on_error, spec[topics.ERRORS].qos)
            create_subscription(self, topics.msg_class(spec[topics.METRICS].msg_type), topics.METRICS,
                                self._on_metrics, spec[topics.METRICS].qos)
            self._metrics_values = metrics_values
            self._decode, self._wire_error = decode, WireError
            # One executor for the monitor's life. ``rclpy.spin_once(node)`` adds the node to the
            # global executor and removes it again at every call, and each of the two triggers the
            # executor's guard condition: two more wait-set builds per wake-up (docs/scale.md,
            # session 11).
            from rclpy.executors import SingleThreadedExecutor

            self._executor = SingleThreadedExecutor(context=self.context)
            clock_in_callbacks(self)
            self._executor.add_node(self)

        def spin_once(self, timeout_sec: float) -> None:
            """One wake-up of the monitor's executor (at most ``timeout_sec`` [s] of waiting)."""
            self._executor.spin_once(timeout_sec=timeout_sec)

        def destroy_node(self):
            self._executor.remove_node(self)
            self._executor.shutdown()
            return super().destroy_node()

        def _on_summary(self, msg):
            try:
                rec = self._decode("summary", msg.data)
            except self._wire_error:
                return
            if rec.get("final"):
                self.summary = rec

        def _on_error(self, msg):
            try:
                rec = self._decode("error", msg.data)
            except self._wire_error:
                return
            self.errors.append(rec)
            self.get_logger().warning(f"[{rec['source']}] {rec['reason']}")

        def _on_metrics(self, msg):
            try:
                self.metrics = self._metrics_values(msg, "mrta")
            except KeyError:
                pass

        def _check(self, children):
            for c in children:
                code = c.proc.poll()
                if code is not None:
                    raise DispatchError(f"node {c.name} exited with code {code} (log {c.log_path}):\n{c.tail()}")

        def wait_for(self, cond, children, timeout_s, *, what):
            deadline = time.monotonic() + timeout_s
            while not cond():
                self._check(children)
                if time.monotonic() > deadline:
                    self.get_logger().warning(f"gave up waiting for {what} after {timeout_s:.0f} s")
                    return False
                self.spin_once(0.05)
            return True

        def supervise(self, children, max_restarts: int) -> None:
            """Restart a child that died (logged with its exit code); give up after max_restarts."""
            for c in children:
                code = c.proc.poll()
                if code is None:
                    continue
                if c.restarts >= max_restarts:
                    raise DispatchError(f"node {c.name} keeps dying (exit code {code}, already restarted "
                                        f"{c.restarts} times, --max-restarts {max_restarts}); giving up "
                                        f"(log {c.log_path}):\n{c.tail()}")
                self.get_logger().error(f"node {c.name} died with exit code {code}; restarting it "
                                        f"({c.restarts + 1}/{max_restarts})")
                _clean_shm()
                c.restart()

        def follow(self, children, *, n_tasks, timeout_s, startup_s, max_restarts=0):
            from tqdm import tqdm

            t0 = time.monotonic()
            bar = tqdm(total=n_tasks or None, desc="delivered", unit="task", file=sys.stderr, disable=None,
                       leave=False)
            try:
                while self.summary is None:
                    self.spin_once(0.1)
                    if max_restarts > 0:
                        self.supervise(children, max_restarts)
                    else:
                        self._check(children)
                    elapsed = time.monotonic() - t0
                    if timeout_s and elapsed > timeout_s:
                        raise DispatchError(f"the run did not finish within {timeout_s:.0f} s")
                    if not self.metrics and elapsed > startup_s:
                        raise DispatchError(f"no metrics from the task_buffer within {startup_s:.0f} s "
                                            "(is discovery working? ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE)")
                    m = self.metrics
                    if m:
                        if m.get("tasks") and bar.total != m["tasks"]:
                            bar.total = m["tasks"]
                        bar.n = int(m.get("delivered", 0))
                        bar.set_postfix_str(f"cost {m.get('cost', 0.0) / 1e3:.2f}e3, t {m.get('now_s', 0.0):.0f} s",
                                            refresh=False)
                        bar.refresh()
            finally:
                bar.close()
            return self.summary

    return Monitor


def _Monitor():
    return _make_monitor_class()()


if __name__ == "__main__":
    sys.exit(main())
