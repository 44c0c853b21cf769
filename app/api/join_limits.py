"""Joining by code is rate-limited: wrong or missing join codes, counted per client address
and per session over a moving minute (the `limits` package), turn further joins into 429
with Retry-After until the window has room again.

Only failed attempts count, so a class of raters joining at once from one address is never
refused for joining; a guesser is, with everyone on its address, for the rest of the
minute. The session's limit (a guess spread over many addresses) holds back only addresses
that sent a wrong code themselves this minute, so no one can lock raters out of a session
by guessing at it. A check and its count are two steps, so a burst of concurrent guesses
can pass the limit by at most the server's request threads; with 60-bit codes that is
harmless. The counts live in the server's memory, as the holds do: one server per database
(app/services/server_lock.py), and a restart forgets them.
"""

from __future__ import annotations

import math
import time

from limits import RateLimitItemPerMinute
from limits.storage import MemoryStorage
from limits.strategies import MovingWindowRateLimiter

NAMESPACE = "join-failure"


class JoinLimiter:
    """Failed joins per address and per session, each at most so many a minute."""

    def __init__(self, *, per_address: int, per_session: int) -> None:
        self._window = MovingWindowRateLimiter(MemoryStorage())
        self._limits = (
            ("address", RateLimitItemPerMinute(per_address)),
            ("session", RateLimitItemPerMinute(per_session)),
        )

    def _keys(self, address: str, session_id: int) -> dict[str, str]:
        return {"address": address, "session": str(session_id)}

    def retry_after_s(self, address: str, session_id: int) -> tuple[int, str] | None:
        """(seconds until a join from `address` to `session_id` may be tried again, "address"
        or "session": whose limit is reached), or None when it may be tried now."""
        keys = self._keys(address, session_id)
        (_, per_address), _ = self._limits
        clean = (
            self._window.get_window_stats(
                per_address, NAMESPACE, "address", keys["address"]
            ).remaining
            == per_address.amount
        )
        for kind, item in self._limits:
            if kind == "session" and clean:
                continue  # an address with no wrong code this minute is not held back
            if not self._window.test(item, NAMESPACE, kind, keys[kind]):
                reset_s = self._window.get_window_stats(
                    item, NAMESPACE, kind, keys[kind]
                ).reset_time
                return max(1, math.ceil(reset_s - time.time())), kind
        return None

    def failed(self, address: str, session_id: int) -> None:
        """Count one wrong or missing join code against the address and the session."""
        keys = self._keys(address, session_id)
        for kind, item in self._limits:
            self._window.hit(item, NAMESPACE, kind, keys[kind])
