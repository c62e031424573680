# Recorder node (mrta_ros.nodes.recorder): every mrta_ros topic into a
# rosbag2-layout MCAP bag. output_dir and robot_ids are given per run by the
# dispatcher (-p output_dir:=DIR -p robot_ids:="['r0','r1']"); an empty list
# cannot be written here (rclpy would read [] as a byte array), so robot_ids
# and topics are left out and default to [].
/**:
  ros__parameters:
    compression: zstd          # zstd | lz4 | none (MCAP chunk compression)
    chunk_size_bytes: 1048576  # [bytes] MCAP chunk size
    max_duration_s: 0.0        # [s] wall time; 0 = no limit
    max_bytes: 0               # [bytes] .mcap size; 0 = no limit
    discovery_period_s: 0.5    # [s] how often extra non-mrta topics are looked up
    drain_timeout_s: 5.0       # [s wall] after the run: wait this long at most for task events in flight
    robot_namespaces: false    # also record /<robot>/odom and /<robot>/battery_state (fleet_sim robot_namespaces)
