"""Log lines about bad input, rate-limited: a peer that floods a topic with malformed
messages must not flood the log too (the counts of /diagnostics keep every one).

`LogLimit` is a token bucket: `burst` lines at once, then one every `period_s` seconds; a
line held back is counted, and the next line let through says how many were. `clip`
shortens the text of a message quoted in a log line.
"""

from __future__ import annotations

BURST = 20
PERIOD_S = 1.0
CLIP = 300  # characters of a quoted message kept in a log line


def clip(text: str, limit: int = CLIP) -> str:
    """`text`, or its first `limit` characters and how long it was."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


class LogLimit:
    def __init__(self, burst: int = BURST, period_s: float = PERIOD_S):
        if burst < 1 or not period_s > 0:
            raise ValueError(f"burst must be >= 1 and period_s > 0, got {burst}, {period_s}")
        self.burst, self.period = burst, period_s
        self.tokens = float(burst)
        self.last: float | None = None
        self.held = 0  # lines held back since the last one let through

    def allow(self, now: float) -> int | None:
        """None: hold this line back; else let it through, and the number of lines held back
        before it. `now`: monotonic seconds."""
        if self.last is not None:
            self.tokens = min(float(self.burst), self.tokens + max(now - self.last, 0.0) / self.period)
        self.last = now
        if self.tokens < 1.0:
            self.held += 1
            return None
        self.tokens -= 1.0
        held, self.held = self.held, 0
        return held

    def line(self, text: str, now: float) -> str | None:
        """The line to log for `text` (naming the lines held back before it), or None to hold it
        back. The caller logs it: rclpy wants one severity per call site, so this never does."""
        held = self.allow(now)
        if held is None:
            return None
        return f"{text} ({held} similar line(s) before this one not logged)" if held else text
