"""The dispatch as visualization_msgs/MarkerArray (/mrta/markers), and back to a picture.

:class:`Scene` folds the graph's records (fleet_state, task requests, lookahead,
assignments, task events) into what is on the floor now; :func:`scene_markers`
draws it for RViz / Foxglove; :func:`draw_markers` draws any MarkerArray (a live
one, or one read from a bag) with matplotlib, so docs/visualisation.md's picture
is the markers themselves. Plain functions over records and messages, no Node.

Marker namespaces (frame ``map``, z = 0 plane; one DELETEALL first, so a marker that
is gone disappears):

=============  ==============  ===================================================
ns             type            what
=============  ==============  ===================================================
floor          LINE_STRIP      the floor outline
docks          CUBE_LIST       charging docks (yellow)
waiting        SPHERE_LIST     waiting tasks' origins, coloured by wait: green at 0 s
                               to red at ``wait_red_s`` and beyond
lookahead      CUBE_LIST       the look-ahead tasks (blue squares under their origins)
assigned       LINE_LIST       per committed task robot -> origin (orange) and
                               origin -> destination (green); a started task's
                               first segment starts at the robot
robots         SPHERE_LIST     robots: grey idle, blue busy, purple charging, red failed
labels         TEXT_VIEW_FACING  "<id> <SOC %>" above each robot (+ " FAILED", or
                               " DEGRADED": the fleet adapter's /diagnostics WARN)
failed         LINE_LIST       a red cross over each failed robot
=============  ==============  ===================================================
"""
from __future__ import annotations

from typing import Dict, Optional

from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from .convert import header
from .records import robot_rows

__all__ = ["Scene", "scene_markers", "draw_markers", "wait_colour"]

GREY = (0.6, 0.6, 0.6, 1.0)
BLUE = (0.15, 0.35, 0.9, 1.0)
PURPLE = (0.6, 0.2, 0.8, 1.0)
RED = (0.9, 0.1, 0.1, 1.0)
ORANGE = (1.0, 0.55, 0.0, 0.9)
GREEN = (0.1, 0.7, 0.2, 0.9)
YELLOW = (0.95, 0.85, 0.1, 1.0)
WHITE = (1.0, 1.0, 1.0, 1.0)
LA_BLUE = (0.2, 0.5, 1.0, 0.5)
DONE = ("delivered", "cancelled", "rejected", "withdrawn")


def wait_colour(wait_s: float, wait_red_s: float) -> tuple:
    """RGBA from green (wait 0) to red (wait >= wait_red_s): r = f, g = 1 - f, f = wait / red."""
    f = min(1.0, max(0.0, wait_s / wait_red_s)) if wait_red_s > 0 else 1.0
    return (f, 1.0 - f, 0.0, 1.0)


class Scene:
    """What is on the floor, from decoded records (``on_<kind>`` per record kind)."""

    def __init__(self):
        self.now = 0.0
        self.floor = None
        self.docks: list = []
        self.robots: list = []
        self.tasks: Dict[str, dict] = {}  # id -> {origin, destination, arrival, status, robot}
        self.la_ids: list = []
        self.degraded: set = set()  # robot ids the fleet adapter reports degraded (bad data)

    def on_diagnostics(self, statuses) -> None:
        """The fleet adapter's per-robot health from /diagnostics: (name, level, hardware_id)
        triples; ``fleet_adapter/<id>`` at level 1 (WARN) is degraded, any other level clears it."""
        for name, level, rid in statuses:
            if name.startswith("fleet_adapter/"):
                (self.degraded.add if int(level) == 1 else self.degraded.discard)(rid)

    def add_tasks(self, tasks) -> None:
        """Task geometry: dicts with id, origin, destination[, arrival] (a scenario or a request)."""
        for t in tasks:
            cur = self.tasks.setdefault(t["id"], {"status": "known", "robot": None})
            cur.update(origin=tuple(t["origin"]), destination=tuple(t["destination"]),
                       arrival=float(t.get("arrival", cur.get("arrival", self.now))))

    def on_task_request(self, rec: dict) -> None:
        self.add_tasks(rec["tasks"] if "tasks" in rec else [rec])

    def on_fleet_state(self, rec: dict) -> None:
        self.now = max(self.now, float(rec["stamp"]))
        if "floor" in rec:
            self.floor = tuple(rec["floor"])
        if "docks" in rec:
            self.docks = [tuple(d) for d in rec["docks"]]
        self.robots = [dict(r) for r in robot_rows(rec)]

    def on_lookahead(self, rec: dict) -> None:
        self.add_tasks(rec["tasks"])
        self.la_ids = [t["id"] for t in rec["tasks"]]
        for t in rec["tasks"]:
            if self.tasks[t["id"]]["status"] in ("known", "accepted"):
                self.tasks[t["id"]]["status"] = "accepted"

    def on_assignment(self, rec: dict) -> None:
        if "origin" in rec and "destination" in rec:
            self.add_tasks([{"id": rec["task_id"], "origin": rec["origin"], "destination": rec["destination"]}])
        t = self.tasks.get(rec["task_id"])
        if t is not None:
            t["status"], t["robot"] = "assigned", rec["robot_id"]
        if rec["task_id"] in self.la_ids:
            self.la_ids.remove(rec["task_id"])

    def on_task_event(self, rec: dict) -> None:
        t = self.tasks.get(rec["task_id"])
        if t is None:
            return
        ev = rec["event"]
        if ev == "accepted" and t["status"] == "known":
            t["status"] = "accepted"
        elif ev in ("assigned", "started", "picked_up"):
            t["status"], t["robot"] = ev, rec.get("robot_id", t["robot"])
        elif ev in DONE or ev == "failed":
            t["status"] = ev if ev in DONE else "accepted"
            if ev in DONE and rec["task_id"] in self.la_ids:
                self.la_ids.remove(rec["task_id"])
        elif ev == "reassigned":
            t["status"], t["robot"] = "accepted", None

    def waiting(self) -> list:
        """Tasks arrived and not committed (the buffer and the look-ahead)."""
        return [(tid, t) for tid, t in self.tasks.items()
                if t["status"] == "accepted" and t.get("arrival", 0.0) <= self.now + 1e-9]


def _c(rgba) -> ColorRGBA:
    return ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


def _p(x, y, z=0.0) -> Point:
    return Point(x=float(x), y=float(y), z=float(z))


def _marker(ns: str, mtype: int, stamp_s: float, frame_id: str, scale, colour=WHITE, mid: int = 0) -> Marker:
    m = Marker(header=header(stamp_s, frame_id), ns=ns, id=mid, type=mtype, action=Marker.ADD)
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = (float(v) for v in scale)
    m.color = _c(colour)
    return m


def scene_markers(scene: Scene, stamp_s: float, frame_id: str = "map", *, wait_red_s: float = 120.0,
                  robot_radius_m: float = 0.5) -> MarkerArray:
    """The MarkerArray of ``scene`` at ``stamp_s`` (see the module docstring for the layers)."""
    out = [Marker(header=header(stamp_s, frame_id), action=Marker.DELETEALL)]
    if scene.floor:
        w, h = scene.floor
        m = _marker("floor", Marker.LINE_STRIP, stamp_s, frame_id, (0.15, 0, 0), WHITE)
        m.points = [_p(0, 0), _p(w, 0), _p(w, h), _p(0, h), _p(0, 0)]
        out.append(m)
    if scene.docks:
        m = _marker("docks", Marker.CUBE_LIST, stamp_s, frame_id, (1.2, 1.2, 0.1), YELLOW)
        m.points = [_p(x, y) for x, y in scene.docks]
        out.append(m)
    waiting = scene.waiting()
    if waiting:
        m = _marker("waiting", Marker.SPHERE_LIST, stamp_s, frame_id, (0.8, 0.8, 0.8))
        m.points = [_p(*t["origin"]) for _, t in waiting]
        m.colors = [_c(wait_colour(scene.now - t.get("arrival", scene.now), wait_red_s)) for _, t in waiting]
        out.append(m)
    la = [scene.tasks[t] for t in scene.la_ids if t in scene.tasks]
    if la:
        m = _marker("lookahead", Marker.CUBE_LIST, stamp_s, frame_id, (1.4, 1.4, 0.05), LA_BLUE)
        m.points = [_p(*t["origin"], -0.05) for t in la]
        out.append(m)
    pos = {r["id"]: (r["x"], r["y"]) for r in scene.robots}
    seg = _marker("assigned", Marker.LINE_LIST, stamp_s, frame_id, (0.12, 0, 0))
    for t in scene.tasks.values():
        if t["status"] not in ("assigned", "started", "picked_up") or t["robot"] not in pos or "origin" not in t:
            continue
        (rx, ry), (ox, oy), (dx, dy) = pos[t["robot"]], t["origin"], t["destination"]
        if t["status"] != "picked_up":
            seg.points += [_p(rx, ry, 0.05), _p(ox, oy, 0.05)]
            seg.colors += [_c(ORANGE)] * 2
            start = (ox, oy)
        else:
            start = (rx, ry)
        seg.points += [_p(*start, 0.05), _p(dx, dy, 0.05)]
        seg.colors += [_c(GREEN)] * 2
    if seg.points:
        out.append(seg)
    if scene.robots:
        m = _marker("robots", Marker.SPHERE_LIST, stamp_s, frame_id, (2 * robot_radius_m,) * 3)
        cross = _marker("failed", Marker.LINE_LIST, stamp_s, frame_id, (0.2, 0, 0), RED)
        for k, r in enumerate(scene.robots):
            failed = r.get("failed", r["state"] in ("failed", "removed"))
            colour = RED if failed else PURPLE if r["state"] in ("charging", "waiting_dock") else \
                GREY if r["state"] == "idle" else BLUE
            m.points.append(_p(r["x"], r["y"], 0.3))
            m.colors.append(_c(colour))
            label = _marker("labels", Marker.TEXT_VIEW_FACING, stamp_s, frame_id, (0, 0, 0.9), WHITE, mid=k)
            label.pose.position = _p(r["x"], r["y"] + 1.2, 1.0)
            label.text = f"{r['id']} {100 * r['soc']:.0f}%" + (" FAILED" if failed else
                                                               " DEGRADED" if r["id"] in scene.degraded else "")
            out.append(label)
            if failed:
                d = 1.2 * robot_radius_m
                x, y = r["x"], r["y"]
                cross.points += [_p(x - d, y - d, 0.6), _p(x + d, y + d, 0.6), _p(x - d, y + d, 0.6),
                                 _p(x + d, y - d, 0.6)]
        out.append(m)
        if cross.points:
            out.append(cross)
    return MarkerArray(markers=out)


def draw_markers(markers, ax, *, title: Optional[str] = None) -> None:
    """Draw a MarkerArray (rclpy or decoded from a bag: only the fields are read) on a
    matplotlib axis, in the map frame's x-y plane."""
    def rgba(c):  # white (for RViz's dark background) is drawn black on paper
        if min(c.r, c.g, c.b) > 0.9:
            return (0.0, 0.0, 0.0, 1.0)
        return (c.r, c.g, c.b, max(0.15, c.a))

    for m in markers.markers:
        if m.action != 0:  # ADD only; DELETE / DELETEALL draw nothing
            continue
        pts = [(p.x, p.y) for p in m.points]
        cols = [rgba(c) for c in m.colors] if len(m.colors) == len(pts) and pts else [rgba(m.color)] * len(pts)
        if m.type == 4:  # LINE_STRIP
            ax.plot([p[0] for p in pts], [p[1] for p in pts], color=rgba(m.color), lw=1.5, zorder=1)
        elif m.type == 5:  # LINE_LIST
            for k in range(0, len(pts) - 1, 2):
                ax.plot([pts[k][0], pts[k + 1][0]], [pts[k][1], pts[k + 1][1]], color=cols[k],
                        lw=2.0 if m.ns == "failed" else 1.0, zorder=4 if m.ns == "failed" else 2)
        elif m.type in (6, 7, 8):  # CUBE_LIST, SPHERE_LIST, POINTS
            if pts:
                size = (m.scale.x * 6.0) ** 2
                ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=size, c=cols,
                           marker="s" if m.type == 6 else "o", zorder=0 if m.ns == "lookahead" else 3,
                           edgecolors="k" if m.ns == "robots" else "none", linewidths=0.5)
        elif m.type == 9:  # TEXT_VIEW_FACING
            ax.text(m.pose.position.x, m.pose.position.y, m.text, fontsize=7, ha="center", va="bottom",
                    zorder=5, color="k")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
