"""QoS profiles, one per class of topic, each with the reason for it.

Importing this module needs rclpy's Python package (``rclpy.qos``) but not
``rclpy.init``. Every profile is KEEP_LAST with an explicit depth.

Compatibility rule that shaped these choices (DDS request/offer): a RELIABLE
publisher serves both RELIABLE and BEST_EFFORT subscribers, a BEST_EFFORT
publisher serves only BEST_EFFORT ones; a TRANSIENT_LOCAL publisher serves
both durabilities, a VOLATILE one only VOLATILE subscribers. So every
publisher here offers RELIABLE, and stock tools (``ros2 topic echo``, RViz,
Foxglove, rosbag2) can subscribe however they like.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = [
    "EVENTS_DEPTH",
    "STATE_DEPTH",
    "EVENTS",
    "ERRORS",
    "STATE",
    "CLOCK",
    "NAV2_IN",
    "LATCHED",
    "describe",
]

#: Depth of the must-not-drop record streams. A dispatch episode has ~505
#: tasks and ~13 events each, published in bursts at one sim instant, so
#: 1000 queued messages per subscriber covers any burst a live subscriber
#: can fall behind by; reliable delivery does the rest.
EVENTS_DEPTH = 1000

#: Depth of periodic state streams, where the newest sample supersedes.
STATE_DEPTH = 10


def _profile(depth: int, reliability: ReliabilityPolicy,
             durability: DurabilityPolicy = DurabilityPolicy.VOLATILE) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=reliability, durability=durability)


#: Task requests, look-ahead, selection, assignments, task events, fleet
#: state and commands, cancels, step_done: RELIABLE, KEEP_LAST 1000,
#: VOLATILE. Losing one loses a task or stalls the lockstep handshake.
#: VOLATILE (not transient-local) so that a restarted node does not replay
#: stale requests or commands; the dispatcher waits for subscribers to match
#: before it publishes.
EVENTS = _profile(EVENTS_DEPTH, ReliabilityPolicy.RELIABLE)

#: /mrta/errors: RELIABLE, KEEP_LAST 100. Diagnostic; a flood of bad input
#: must not hold 1000 copies per subscriber.
ERRORS = _profile(100, ReliabilityPolicy.RELIABLE)

#: /fleet/poses, /fleet/<id>/odom, /fleet/<id>/battery, /mrta/metrics:
#: RELIABLE, KEEP_LAST 10. Periodic and superseded by the next sample, so a
#: shallow queue; RELIABLE rather than BEST_EFFORT because a best-effort
#: publisher is invisible to reliable subscribers (RViz displays and
#: rosbag2 default to reliable), while a reliable one also serves
#: best-effort (sensor-data) subscribers. On loopback with tens of robots at
#: 20 Hz the retransmission cost is negligible.
STATE = _profile(STATE_DEPTH, ReliabilityPolicy.RELIABLE)

#: /clock: RELIABLE, KEEP_LAST 10. rclpy's own use_sim_time subscriber
#: (rclpy/time_source.py, Jazzy) asks for BEST_EFFORT depth 1 and rclcpp's
#: ClockQoS is best-effort too; a reliable publisher serves them and also
#: reliable subscribers such as ``ros2 topic echo`` or a bag recorder.
CLOCK = _profile(STATE_DEPTH, ReliabilityPolicy.RELIABLE)

#: The fleet adapter's subscriptions to a robot's Nav2 topics (odom, amcl_pose,
#: battery_state): BEST_EFFORT, VOLATILE, KEEP_LAST 10. A best-effort subscriber
#: matches every publisher (reliable or best-effort, volatile or transient-local such
#: as AMCL's), and a lost sample is superseded by the next.
NAV2_IN = _profile(STATE_DEPTH, ReliabilityPolicy.BEST_EFFORT)

#: /mrta/summary: RELIABLE, TRANSIENT_LOCAL, KEEP_LAST 1 ("latched"): a
#: subscriber that joins after the run still gets the last summary. A
#: subscriber must also ask for TRANSIENT_LOCAL to receive it late.
LATCHED = _profile(1, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)


def describe(profile: QoSProfile) -> str:
    """Short text such as ``reliable, volatile, keep_last 1000`` (for docs and logs)."""
    history = profile.history.name.lower()
    depth = f" {profile.depth}" if profile.history == HistoryPolicy.KEEP_LAST else ""
    return f"{profile.reliability.name.lower()}, {profile.durability.name.lower()}, {history}{depth}"
