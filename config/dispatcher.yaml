# dispatcher (mrta_ros.launch.dispatcher): brings the graph up; command-line flags win.
/**:
  ros__parameters:
    policy: mrtagent          # falls back to bfo (and says so) when no checkpoint can be loaded
    rtf: 1.0                  # real time only (--rtf X|max)
    startup_timeout_s: 60.0   # [s wall] for the graph to answer its first request
    stop_timeout_s: 10.0      # [s wall] SIGINT -> SIGTERM -> SIGKILL escalation step
    recorder_wait_s: 15.0     # [s wall] wait for the recorder to subscribe before starting
    max_restarts: 3           # a node that dies is restarted (and counted) at most this often
