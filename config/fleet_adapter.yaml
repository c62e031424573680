# fleet_adapter node (nav2_adapter.node): drives a fleet of Nav2 robots
# (docs/real_robots.md). Times are session seconds (sim seconds under use_sim_time).
/**:
  ros__parameters:
    scenario: ""              # required: floor, docks, the robots' ids and starting guesses (the dispatcher passes its --scenario)
    model_config: ""
    frame_id: map             # goals are sent, and poses read, in this frame
    state_period_s: 0.1       # [s wall] fleet_state at least this often
    # leg completion: within pos_tol_m of the goal and at most speed_tol_mps
    pos_tol_m: 0.25
    speed_tol_mps: 0.15
    full_soc: 0.999           # charging ends when battery_state.percentage reaches this (the model charges to 1.0)
    # faults the adapter detects
    stale_s: 10.0             # no valid pose for this long -> the robot is reported failed
    join_s: 60.0              # a robot never seen since the start: failed after this long
    stuck_s: 120.0            # no progress_m towards the goal for this long -> failed
    progress_m: 0.5
    goal_resend_s: 10.0       # a robot at rest short of its goal gets the goal again
    off_floor_m: 1.0          # poses further than this off the floor are refused
    degraded_s: 30.0          # a robot stays "degraded" this long after bad data
    error_every_s: 5.0        # at most one error record per robot and reason per this
    tick_s: 0.05              # [s wall] evaluation timer (also on every pose)
    # the robots: ids (empty = the scenario's); robots listed here but not in the scenario
    # join the fleet when they first report a valid pose
    # robots: [r0, r1, r2, r3, r4, r5, r6, r7, r8, r9, r10]   # r10: not in the scenario, joins when it reports
    # per robot (all optional): namespace (default /<id>), pose_source odom | amcl_pose,
    # v_max_mps / a_max_mps2 / radius_m (default: the scenario's, then config/model.yaml),
    # pickup_s / dropoff_s dwell (default: the model's)
    # r0:
    #   namespace: /r0
    #   pose_source: amcl_pose
