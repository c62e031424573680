"""Online planning over the known buffer: a compiled rollout engine (engine.py) and the
``plan`` policy (planner.py). docs/planning.md describes the method and its measurements."""
