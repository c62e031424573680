"""The fleet adapter: drive a fleet of Nav2 robots from the dispatcher (docs/real_robots.md).

``session`` is the pure logic (``Nav2Fleet``: ``sim_node.fleet.SimFleet``'s job machine on
the robots' reports; ``Nav2Session``: the fleet side of the handshake); ``node`` the thin
rclpy node ``fleet_adapter``. A package of its own above the protocol, like ``sim_node``,
whose job machine it reuses.
"""
