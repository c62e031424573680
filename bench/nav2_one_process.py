"""The ``--fleet nav2`` graph in one process, no DDS: where robots wait and why they fail.

The task buffer's session (``BufferSession``, real time), the policy in place of planner and
executor (bfo by default), the fleet adapter's session (``Nav2Session``) and the Nav2
stand-in (``Nav2StandIn``) on one virtual clock (session time = the stand-in's sim time),
every record through the wire codec. Odom every 0.5 s, battery every 1 s, the adapter's
evaluation every ``tick_s`` and a fleet_state every 2 s (the node's 0.1 s wall at rtf 20),
as in ``mrta-dispatcher --fleet nav2 --rtf 20``; ``--lag-s X`` delays each goal by a
uniform [0, X] s (seeded), a stand-in for DDS latency. Prints the final summary, every fail
request of the adapter (with the robot's phase and what stood at its goal), and the
longest waits of ``Nav2Session``'s waiting-its-turn rule (docs/real_robots.md).

    PYTHONPATH=. python bench/nav2_one_process.py [--seed 1] [--lag-s 1.0] [--policy bfo]

Deterministic for a given seed (no wall clock in the loop). The session before the waiting
rule runs with ``PYTHONPATH=<a checkout of eda6d56's nav2_adapter>`` (no waits are then
logged). Session 10, default scenario, bfo: before the rule, no delay and seeds 1-8 (lag
1 s) each delivered 505 of 505 with no fail request (seed 1: cost 18256.0, seed 2:
18074.0); after it, seeds 0-2 the same (seed 1 and 2 at the same costs: the rule changes
nothing while no robot would be failed), and the waits it logged lasted at most 4 s, most
of them queued robots near their waiting spots in the charging wave at ~1415-1470 s.
"""
from __future__ import annotations

import argparse
import copy
import math

import numpy as np

from mrta_msgs_py.records import decode, encode
from mrta_ros.core.config import load_model_config
from mrta_ros.core.env import DispatchEnv
from mrta_ros.core.registry import make_policy
from mrta_ros.core.scenario import default_scenario_path, load_scenario
from mrta_ros.protocol.buffer_session import BufferSession
from mrta_ros.protocol.codec import observation_from_lookahead
from mrta_ros.protocol.delta import LookaheadDecoder
from mrta_ros.protocol.remote_fleet import RemoteFleet
from nav2_adapter.session import AdapterParams, Nav2Fleet, Nav2Session
from sim_node.fleet import PHASE_NAMES
from sim_node.nav2_iface import Nav2StandIn


def wire(kind, rec):
    return decode(kind, encode(kind, rec))


def run(path=None, *, policy="bfo", params=None, seed=None, lag_s=1.0, t_max_s=6000.0, echo=print):
    """One episode; returns {summary, fails [(t, id, phase, text)], waits [(s, t0, id, phase, held by)],
    deadlocks_broken, collisions, t}."""
    sc = load_scenario(path or default_scenario_path())
    cfg = load_model_config(None)
    p = params or AdapterParams(stale_s=100.0, join_s=200.0)  # the dispatcher's at rtf 20
    robots = Nav2StandIn(copy.deepcopy(sc), cfg)
    sess = Nav2Session(Nav2Fleet(copy.deepcopy(sc), cfg, [], p), list(sc.robot_ids), params=p)
    clock = [0.0]
    buf = BufferSession(DispatchEnv(copy.deepcopy(sc), cfg, fleet=RemoteFleet, motion="lqr_apf"),
                        lockstep=False, wall=lambda: clock[0])
    pol, dec = make_policy(policy), LookaheadDecoder()
    rng = np.random.default_rng(seed) if seed is not None else None
    to_buf, to_sess, goals_due = [], [], []
    out = {"summary": None, "fails": [], "waits": []}
    waiting = {}

    def from_buffer(records):
        for kind, rec in records:
            if kind == "log":
                continue
            rec = wire(kind, rec)
            if kind == "lookahead":
                table = dec.apply(rec)
                obs = observation_from_lookahead(rec, cfg, table)
                slot = pol.choose_task(obs)
                r = pol.choose_robot(obs, slot)
                to_buf.append(("selection", {"epoch": rec["epoch"], "slot": slot,
                                             "task_id": rec["tasks"][int(obs.la_tasks[slot])]["id"],
                                             "robot_id": table.ids[r], "policy": policy}))
            elif kind in ("assignment", "fleet_command", "step_done"):
                to_sess.append((kind, rec))
            elif kind == "summary" and rec.get("final"):
                out["summary"] = rec

    def from_session(records):
        f = sess.fleet
        for kind, rec in records or ():
            if kind == "goal":
                if rng is None:
                    robots.on_goal(rec["robot_id"], rec["x"], rec["y"])
                else:
                    goals_due.append((clock[0] + rng.uniform(0.0, lag_s), rec["robot_id"], rec["x"], rec["y"]))
            elif kind == "fleet_state":
                to_buf.append((kind, rec))
            elif kind == "fleet_command":
                to_buf.append((kind, rec))
            elif kind == "error" and "no progress" in rec["reason"]:
                rid = rec["reason"][1:].split("]")[0]
                j = sess.robot_ids.index(rid)
                g = f.dyn.goals[j]
                near = np.hypot(*(f.dyn.state[:, :2] - g).T)
                near[j] = np.inf
                k = int(np.argmin(near))
                text = (f"{rec['reason']}; {PHASE_NAMES[f.phase[j]]}, {math.hypot(*(f.dyn.state[j, :2] - g)):.2f} m "
                        f"from its goal; nearest to the goal {sess.robot_ids[k]} ({PHASE_NAMES[f.phase[k]]}) "
                        f"{near[k]:.2f} m")
                out["fails"].append((clock[0], rid, PHASE_NAMES[f.phase[j]], text))
                echo(f"t={clock[0]:.1f} {text}")

    def pump():
        while to_buf or to_sess:
            while to_sess:
                kind, rec = to_sess.pop(0)
                sess.now = max(sess.now, clock[0])
                if kind == "step_done":
                    if rec["node"] != "task_buffer":
                        continue
                    fn, rec = sess.on_step, {k: v for k, v in rec.items() if k not in ("until", "finish")}
                elif kind == "assignment":
                    fn = sess.on_assignment
                elif "seq" in rec:
                    fn = sess.on_command
                else:
                    continue
                try:
                    st = fn(rec)
                except (ValueError, KeyError):
                    st = sess.state()
                if st is not None:
                    to_buf.append(("fleet_state", st))
                from_session(sess.pop())
            while to_buf:
                kind, rec = to_buf.pop(0)
                rec = wire(kind, rec)
                if kind == "fleet_state":
                    from_buffer(buf.on_fleet_state(rec))
                elif kind == "selection":
                    from_buffer(buf.on_selection(rec))
                elif kind == "fleet_command":
                    from_buffer(buf.on_command(rec))

    def note_waits(t):
        f = sess.fleet
        for j, rid in enumerate(sess.robot_ids):
            w = getattr(sess.health[rid], "waiting_for", "")  # "" before the waiting rule
            if w and rid not in waiting:
                waiting[rid] = (t, PHASE_NAMES[f.phase[j]], w)
            elif not w and rid in waiting:
                t0, ph, who = waiting.pop(rid)
                out["waits"].append((t - t0, t0, rid, ph, who))

    sess.start(0.0)
    from_buffer(buf.sync_request())
    pump()
    last_odom = last_batt = last_state = -math.inf
    while out["summary"] is None and clock[0] < t_max_s:
        robots.run_for(p.tick_s)
        t = clock[0] = robots.now
        due = [g for g in goals_due if g[0] <= t]
        goals_due[:] = [g for g in goals_due if g[0] > t]
        for _, rid, x, y in due:
            robots.on_goal(rid, x, y)
        if t - last_odom >= 0.5:
            last_odom = t
            for j, rid in enumerate(robots.robot_ids):
                o = robots.odom(j)
                if o is not None:
                    from_session(sess.on_pose(rid, *o, t))
        if t - last_batt >= 1.0:
            last_batt = t
            for j, rid in enumerate(robots.robot_ids):
                from_session(sess.on_battery(rid, *robots.battery(j), t))
        from_session(sess.tick(t))
        if t - last_state >= 2.0:
            last_state = t
            to_buf.append(("fleet_state", sess.state()))
        pump()
        if not buf.busy:
            from_buffer(buf.idle_kick())
            pump()
        note_waits(t)
    out.update(t=clock[0], deadlocks_broken=int(robots.dyn.deadlocks_broken), collisions=int(robots.dyn.collisions))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=None)
    ap.add_argument("--policy", default="bfo")
    ap.add_argument("--seed", type=int, default=None, help="seed of the goal delays (none: no delay)")
    ap.add_argument("--lag-s", type=float, default=1.0, help="goals delayed by uniform [0, X] s [sim]")
    ap.add_argument("--top", type=int, default=8, help="longest waits to print")
    a = ap.parse_args(argv)
    r = run(a.scenario, policy=a.policy, seed=a.seed, lag_s=a.lag_s)
    s = r["summary"] or {}
    print({k: s.get(k) for k in ("tasks", "delivered", "cost", "failed_robots", "reassigned")},
          f"sim {r['t']:.1f} s, fail requests {len(r['fails'])}, waits {len(r['waits'])}, "
          f"deadlocks broken {r['deadlocks_broken']}, collisions {r['collisions']}")
    for d, t0, rid, ph, who in sorted(r["waits"], reverse=True)[:a.top]:
        print(f"  wait {d:6.1f} s from t={t0:.1f}: {rid} ({ph}) for {who}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
