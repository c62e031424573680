#!/bin/bash
# Per-thread CPU of the graph's fleet_sim and task_buffer processes, sampled every 2 s while
# a run goes on (the last sample of each process stays in /tmp/threads.<pid>: "pid node
# thread=ticks ..."; ticks are utime + stime in clock ticks, 100 per second here). Fast DDS
# names its threads dds.*; the node's main thread is the "python" with most ticks.
#   bench/thread_cpu.sh &  SAMPLER=$!
#   flock /tmp/mrta-dds.lock env ROS_DOMAIN_ID=100 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_LOG_DIR=/tmp/log100 \
#       nice -n 5 .venv/bin/python bench/bench_scale.py --robots 1000 --tasks 1000 --modes graph --out /tmp/T11
#   kill $SAMPLER; cat /tmp/threads.[0-9]*
rm -f /tmp/threads.[0-9]*
while true; do
  for pid in $(pgrep -f "fleet_sim|task_buffer"); do
    [ -d /proc/$pid/task ] || continue
    node=$(tr '\0' ' ' < /proc/$pid/cmdline | grep -o "fleet_sim\|task_buffer" | head -1)
    [ -z "$node" ] && continue
    snap=$(for t in /proc/$pid/task/*; do
             n=$(cat $t/comm 2>/dev/null); s=$(cut -d')' -f2 $t/stat 2>/dev/null | awk '{print $12+$13}')
             echo "$n=$s"
           done | sort | tr '\n' ' ')
    echo "$pid $node $snap" > /tmp/threads.$pid
  done
  sleep 2
done
