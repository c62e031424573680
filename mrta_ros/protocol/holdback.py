"""Which of the task buffer's outputs go out now and which wait for the epoch to close (pure)."""
from __future__ import annotations

__all__ = ["HoldBack"]


class HoldBack:
    """Which of the task buffer's outputs to publish now, and which to hold.

    While a decision is in flight (an epoch open), informational outputs (``task_event``,
    ``summary``) are held, in order, and released when the epoch closes: each message wakes
    every subscriber's process, and on a small machine those would take the cores the planner
    and executor need at that moment. Everything else (what another node waits on, and
    errors) goes out at once. Held outputs are never older than ``max_s`` [s]: ``due(now)``
    tells the node's timer to release them (a silent planner must not silence the events).
    """

    KINDS = ("task_event", "summary")

    def __init__(self, max_s: float = 0.05):
        self.max_s = float(max_s)
        self.held: list = []
        self.since = 0.0

    def route(self, outputs, *, deciding: bool, now: float) -> list:
        """The outputs to publish now, in order (held ones first where they must precede)."""
        out = []
        for kind, rec in outputs:
            if kind in self.KINDS:
                if deciding:
                    if not self.held:
                        self.since = now
                    self.held.append((kind, rec))
                    continue
                out += self.release()
            out.append((kind, rec))
        if not deciding:
            out += self.release()
        return out

    def release(self) -> list:
        held, self.held = self.held, []
        return held

    def due(self, now: float) -> bool:
        return bool(self.held) and now - self.since > self.max_s
