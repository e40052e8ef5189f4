"""The progress line of a long run: one per training chunk."""

from __future__ import annotations

import sys
import time


class Progress:
    """Prints one line per training chunk: episodes done, agent steps/s, elapsed, ETA."""

    def __init__(self, name: str, total_episodes: int, stream=sys.stderr):
        self.name, self.total, self.stream = name, total_episodes, stream
        self.start = time.perf_counter()

    def update(self, episodes_done: int, agent_steps: int) -> None:
        elapsed = time.perf_counter() - self.start
        frac = episodes_done / max(self.total, 1)
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        print(f"[{self.name}] train episodes {episodes_done}/{self.total} ({100 * frac:5.1f}%) "
              f"| {agent_steps / max(elapsed, 1e-9):,.0f} agent-steps/s | {elapsed:6.1f}s elapsed "
              f"| ETA {eta:6.1f}s", file=self.stream, flush=True)
