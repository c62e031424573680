"""mrta_msgs_py.markers: records -> Scene -> MarkerArray -> matplotlib (no rclpy.init)."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from mrta_msgs_py.markers import Scene, draw_markers, scene_markers, wait_colour  # noqa: E402


def robot(rid, x, y, state="idle", soc=0.8, **kw):
    return {"id": rid, "x": x, "y": y, "vx": 0.0, "vy": 0.0, "soc": soc, "state": state, "queued": [],
            "free_time": 0.0, "free_x": x, "free_y": y, "free_soc": soc, **kw}


@pytest.fixture
def scene():
    s = Scene()
    s.add_tasks([{"id": "t0", "origin": [1, 1], "destination": [5, 5], "arrival": 0.0},
                 {"id": "t1", "origin": [2, 8], "destination": [9, 1], "arrival": 10.0},
                 {"id": "t2", "origin": [3, 3], "destination": [4, 4], "arrival": 50.0},
                 {"id": "t3", "origin": [6, 6], "destination": [7, 7], "arrival": 5.0}])
    s.on_fleet_state({"stamp": 40.0, "floor": [12, 12], "docks": [[0, 6], [12, 6]],
                      "robots": [robot("r0", 1, 2, "to_origin"), robot("r1", 8, 8, "failed", 0.31, failed=True),
                                 robot("r2", 4, 4, "to_destination")]})
    for tid in ("t0", "t1", "t3"):
        s.on_task_event({"task_id": tid, "event": "accepted", "stamp": 10.0})
    s.on_lookahead({"epoch": 3, "stamp": 40.0, "padded_to": 5, "robots": [], "elig": [],
                    "tasks": [{"id": "t1", "origin": [2, 8], "destination": [9, 1], "arrival": 10.0,
                               "la_entry": 10.0}]})
    s.on_assignment({"epoch": 2, "task_id": "t0", "robot_id": "r0", "policy": "bfo", "stamp": 30.0})
    s.on_assignment({"epoch": 2, "task_id": "t3", "robot_id": "r2", "policy": "bfo", "stamp": 30.0,
                     "origin": [6, 6], "destination": [7, 7]})
    s.on_task_event({"task_id": "t3", "event": "picked_up", "robot_id": "r2", "stamp": 35.0})
    return s


def by_ns(arr):
    return {m.ns: m for m in arr.markers if m.action == Marker.ADD and m.type != Marker.TEXT_VIEW_FACING}


def test_layers(scene):
    arr = scene_markers(scene, 40.0, wait_red_s=60.0)
    assert arr.markers[0].action == Marker.DELETEALL
    ns = by_ns(arr)
    assert set(ns) == {"floor", "docks", "waiting", "lookahead", "assigned", "robots", "failed"}
    assert [(p.x, p.y) for p in ns["floor"].points] == [(0, 0), (12, 0), (12, 12), (0, 12), (0, 0)]
    # waiting: t1 only (t0, t3 committed; t2 not arrived); its wait 30 s of 60 -> half red
    assert [(p.x, p.y) for p in ns["waiting"].points] == [(2, 8)]
    c = ns["waiting"].colors[0]
    assert (c.r, c.g) == (0.5, 0.5)
    assert [(p.x, p.y) for p in ns["lookahead"].points] == [(2, 8)]
    # t0 (assigned, not picked up): r0 -> origin (orange), origin -> destination; t3 picked up: r2 -> dest
    pts = ns["assigned"].points
    segs = [((a.x, a.y), (b.x, b.y)) for a, b in zip(pts[::2], pts[1::2], strict=True)]
    assert segs == [((1, 2), (1, 1)), ((1, 1), (5, 5)), ((4, 4), (7, 7))]
    labels = [m.text for m in arr.markers if m.type == Marker.TEXT_VIEW_FACING]
    assert labels == ["r0 80%", "r1 31% FAILED", "r2 80%"]
    assert len(ns["failed"].points) == 4  # one cross
    assert [round(c.r, 2) for c in ns["robots"].colors] == [0.15, 0.9, 0.15]


def test_delivered_and_reassigned(scene):
    scene.on_task_event({"task_id": "t3", "event": "delivered", "robot_id": "r2", "stamp": 41.0})
    scene.on_task_event({"task_id": "t0", "event": "reassigned", "stamp": 41.0})
    ns = by_ns(scene_markers(scene, 41.0))
    assert "assigned" not in ns
    assert sorted((p.x, p.y) for p in ns["waiting"].points) == [(1, 1), (2, 8)]


def test_wait_colour():
    assert wait_colour(0.0, 120.0) == (0.0, 1.0, 0.0, 1.0)
    assert wait_colour(500.0, 120.0) == (1.0, 0.0, 0.0, 1.0)


def test_draw_markers(scene, tmp_path):
    fig, ax = plt.subplots()
    draw_markers(scene_markers(scene, 40.0), ax, title="t")
    assert len(ax.lines) == 1 + 3 + 2 and len(ax.collections) == 4 and len(ax.texts) == 3
    fig.savefig(tmp_path / "m.png")
    plt.close(fig)


def test_degraded_robots_are_labelled_from_the_adapters_diagnostics(scene):
    def labels():
        return {m.text.split()[0]: m.text for m in scene_markers(scene, 40.0).markers
                if m.type == Marker.TEXT_VIEW_FACING}

    assert labels()["r0"] == "r0 80%"
    scene.on_diagnostics([("fleet_adapter/r0", 1, "r0"), ("fleet_adapter/r2", 0, "r2"), ("fleet_sim", 1, "fleet_sim")])
    got = labels()
    assert got["r0"] == "r0 80% DEGRADED" and got["r2"] == "r2 80%" and got["r1"] == "r1 31% FAILED"
    scene.on_diagnostics([("fleet_adapter/r0", 0, "r0")])  # ok again
    assert labels()["r0"] == "r0 80%"
