"""An independent, deliberately plain re-implementation of SPEC.md for FIFO and BFO.

Object per robot, Python loops, no numpy; written from the SPEC text, not from
mrta_ros.core.env, to cross-check it on random scenarios (exact to rounding).
"""
import math


def t_travel(d, v, a):
    return d / v + v / a if d >= v * v / a else 2.0 * math.sqrt(d / a)


def dist(p, q):
    return math.hypot(p[0] - q[0], p[1] - q[1])


class Robot:
    def __init__(self, pos, soc, v, a):
        self.pos = tuple(pos)  # where it will be when free
        self.soc = soc  # SOC when free
        self.v, self.a = v, a  # its own limits (SPEC: per-robot values over the model's)
        self.free = 0.0  # when free of all work, charging included
        self.starts = []  # exec starts of commitments


def reference_run(doc, cfg, policy, log=None):
    """Run ``policy`` ('fifo' or 'bfo') on a scenario document; returns (cost, trto, ttgt, pairs).

    Robots may carry their own ``v_max`` / ``a_max`` (else the model's); a robot charges at
    ``charge_rate_factor`` times its own discharge rate at its own top speed. If ``log`` is a
    dict, it is filled with task id -> (robot id, TRTO [m], TTGT [s], execution start [s])."""
    cap = cfg.battery_capacity_m
    docks = [(d["x"], d["y"]) for d in doc["docks"]]
    dock_free = [0.0] * len(docks)
    robots = [Robot((r["x"], r["y"]), r["soc"], r.get("v_max", cfg.v_max_mps), r.get("a_max", cfg.a_max_mps2))
              for r in doc["robots"]]
    tasks = doc["tasks"]

    def charge(r, ready):
        best = None
        for k, dk in enumerate(docks):
            d = dist(r.pos, dk)
            start = max(ready + t_travel(d, r.v, r.a), dock_free[k])
            if best is None or start < best[0]:
                best = (start, k, d)
        start, k, d = best
        rate = cfg.charge_rate_factor * r.v / cap  # SOC per second
        end = start + (1.0 - (r.soc - d / cap)) / rate
        dock_free[k] = end
        r.free, r.pos, r.soc = end, docks[k], 1.0

    for r in robots:
        if r.soc < cfg.charge_threshold:
            charge(r, 0.0)

    def nearest_dock(p):
        return min(dist(p, dk) for dk in docks)

    def feasible(r, t, now):
        unstarted = sum(1 for s in r.starts if s > now)
        if unstarted >= cfg.max_unstarted:
            return False
        o, d = t["origin"], t["destination"]
        need = (dist(r.pos, o) + dist(o, d) + nearest_dock(d)) / cap
        return r.soc - need >= cfg.reserve_soc

    def pickup(r, t, now):
        return max(now, r.free) + t_travel(dist(r.pos, t["origin"]), r.v, r.a)

    now, nxt, buf, entry = 0.0, 0, [], {}
    trto = ttgt = 0.0
    pairs = []
    while True:
        while nxt < len(tasks) and tasks[nxt]["arrival"] <= now:
            buf.append(nxt)
            nxt += 1
        for i in buf[:cfg.la_length]:
            entry.setdefault(i, now)
        if nxt >= len(tasks) and not buf:
            break
        la = buf[:cfg.la_length]
        idle = any(r.free <= now for r in robots)
        cands = [(pos, i, j) for pos, i in enumerate(la) for j, r in enumerate(robots)
                 if feasible(r, tasks[i], now)]
        if la and idle and cands:
            if policy == "fifo":
                first = min({pos for pos, _, _ in cands})
                cands = [c for c in cands if c[0] == first]
            best = min(cands, key=lambda c: (pickup(robots[c[2]], tasks[c[1]], now), c[0], c[2]))
            _, i, j = best
            r, t = robots[j], tasks[i]
            start = max(now, r.free)
            d1, d2 = dist(r.pos, t["origin"]), dist(t["origin"], t["destination"])
            trto += d1
            ttgt += start - entry[i]
            pairs.append((t["id"], doc["robots"][j]["id"]))
            if log is not None:
                log[t["id"]] = (doc["robots"][j]["id"], d1, start - entry[i], start)
            if start > now:
                r.starts.append(start)
            r.free = start + t_travel(d1, r.v, r.a) + t_travel(d2, r.v, r.a) + cfg.pickup_s + cfg.dropoff_s
            r.pos = tuple(t["destination"])
            r.soc -= (d1 + d2) / cap
            if r.soc < cfg.charge_threshold:
                charge(r, r.free)
            buf.remove(i)
            continue
        if la and idle and not cands:
            for r in robots:
                if r.free <= now and r.soc < 1.0 and not any(
                        feasible(r, tasks[i], now) for i in la):
                    charge(r, now)
        times = [r.free for r in robots if r.free > now]
        times += [s for r in robots for s in r.starts if s > now]
        if nxt < len(tasks):
            times.append(tasks[nxt]["arrival"])
        now = min(times)
    return trto + cfg.alpha * ttgt, trto, ttgt, pairs
