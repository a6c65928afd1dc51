"""The receiver's UTC for the track table's future/stale checks, robust to clock steps (pure).

Why. The future/stale checks compare a producer's ``stamp_utc_ns`` with the receiver's UTC at
arrival. If the companion's UTC clock steps (an NTP step, a GNSS time glitch, ``date -s``) and
stays there, a plain comparison rejects every track from then on, and a required source looks
silent for good. Which reading is right, the one before the step or the one after, cannot be
known from the clock alone: at boot a board without a real-time clock steps from a wrong time to
the right one, while a bad time source steps from the right time to a wrong one.

How. Every receipt carries both receiver clocks, monotonic and UTC, read together. Their
difference (UTC minus monotonic) only drifts slowly while NTP slews; a change of more than
``step_s`` is a step. After a step the old time base, carried forward on the monotonic clock,
and the new one are both kept, and a stamp passes if it is timely against either. The tracks
decide: once ``confirm`` timely tracks in a row agree with only one of the two, that one is
kept and the other is dropped (if the system clock stays on a rejected reading, it is ignored
until it comes back within ``step_s`` of the kept one). Freshness (age, expiry, required-source
silence) never uses UTC at all: it runs on the monotonic clock throughout.

What a producer can do with this: its stamps may pick which of our two readings is kept after a
step of our clock, and nothing else; a stamp must still be timely against one of them.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["UtcReference"]


@dataclass(slots=True)
class UtcReference:
    """Turns (monotonic, UTC) receive readings into the reference time(s) stamps are judged by.

    Attributes:
        step_s: A change of UTC minus monotonic larger than this is a step of the UTC clock.
        confirm: Timely tracks in a row that must agree with only one time base to settle it.
        steps: Steps detected so far.
        followed: Steps settled in favour of the new reading (the clock was corrected).
        ignored: Steps settled in favour of the old time base (the clock went wrong).
    """

    step_s: float = 0.5
    confirm: int = 3
    steps: int = 0
    followed: int = 0
    ignored: int = 0
    _anchor_ns: int | None = None
    _candidate_ns: int | None = None
    _ignored_ns: int | None = None
    _votes: int = 0  # > 0: for the candidate, < 0: for the anchor

    def __post_init__(self) -> None:
        if not self.step_s > 0.0 or self.confirm < 1:
            raise ValueError("UtcReference needs step_s > 0 and confirm >= 1")

    @property
    def unsettled(self) -> bool:
        """True while a step waits for the tracks to tell which time base is right."""
        return self._candidate_ns is not None

    def references(self, recv_mono_s: float, recv_utc_ns: int) -> tuple[int, int | None]:
        """The receiver UTC(s), ns, that a stamp received at these readings is judged against.

        Returns:
            ``(reference, alternative)``: the time base in use and, while a step is unsettled,
            the other one (else None).
        """
        offset = recv_utc_ns - round(recv_mono_s * 1e9)
        step_ns = self.step_s * 1e9
        anchor = self._anchor_ns
        if anchor is None or abs(offset - anchor) <= step_ns:
            # No step (or the clock came back): follow the system clock, including its slewing.
            self._anchor_ns = offset
            self._candidate_ns = self._ignored_ns = None
            self._votes = 0
            return recv_utc_ns, None
        mono_ns = recv_utc_ns - offset
        if self._ignored_ns is not None and abs(offset - self._ignored_ns) <= step_ns:
            self._ignored_ns = offset  # still on the reading the tracks refused
            return mono_ns + anchor, None
        candidate = self._candidate_ns
        if candidate is None or abs(offset - candidate) > step_ns:
            self.steps += 1
            self._votes = 0
            self._ignored_ns = None
        self._candidate_ns = offset
        return mono_ns + anchor, recv_utc_ns

    def vote(self, reference_ok: bool, alternative_ok: bool) -> None:
        """Fold in whether a timely track agreed with the reference, the alternative, or both."""
        if self._candidate_ns is None or reference_ok == alternative_ok:
            return
        if alternative_ok:
            self._votes = max(self._votes, 0) + 1
        else:
            self._votes = min(self._votes, 0) - 1
        if self._votes >= self.confirm:
            self._anchor_ns, self._candidate_ns = self._candidate_ns, None
            self.followed += 1
            self._votes = 0
        elif -self._votes >= self.confirm:
            self._ignored_ns, self._candidate_ns = self._candidate_ns, None
            self.ignored += 1
            self._votes = 0
