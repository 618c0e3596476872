"""REP-155 style short person ids: 5 lowercase letters, and their integer wire code.

The keypoint PointCloud2 carries the id in a UINT32 field ``person`` as the base-26 value
of the string (``'a'`` = 0 ... ``'z'`` = 25, most significant letter first), so
``"aaaaa"`` -> 0 and ``"zzzzz"`` -> 26**5 - 1 = 11 881 375 (< 2**32).
"""
from __future__ import annotations

import random
from collections import deque
from typing import Iterable, Mapping, Optional

from .errors import InputValueError

ID_LENGTH = 5
ID_ALPHABET = "abcdefghijklmnopqrstuvwxyz"
MAX_CODE = 26 ** ID_LENGTH - 1


def is_valid_id(s: str) -> bool:
    return isinstance(s, str) and len(s) == ID_LENGTH and all(c in ID_ALPHABET for c in s)


def encode_id(s: str) -> int:
    """``"abcde"`` -> its base-26 integer code; raises :class:`InputValueError` if malformed."""
    if not is_valid_id(s):
        raise InputValueError(f"person id: expected {ID_LENGTH} lowercase letters a-z, got {s!r}")
    code = 0
    for c in s:
        code = code * 26 + (ord(c) - 97)
    return code


def decode_id(code: int) -> str:
    """Inverse of :func:`encode_id`; raises :class:`InputValueError` outside [0, 26**5)."""
    try:
        code = int(code)
    except (TypeError, ValueError) as exc:
        raise InputValueError(f"person code: expected an integer, got {code!r}") from exc
    if not 0 <= code <= MAX_CODE:
        raise InputValueError(f"person code: expected 0..{MAX_CODE}, got {code}")
    chars = []
    for _ in range(ID_LENGTH):
        code, r = divmod(code, 26)
        chars.append(ID_ALPHABET[r])
    return "".join(reversed(chars))


class IdGenerator:
    """Random short ids from a seeded :class:`random.Random`; never repeats one of its last
    ``remember`` ids (default 1 000 000, ~90 MB at most; every downstream stage forgets a
    person seconds after it is gone) and avoids any ids passed as ``taken``. Each new id
    costs O(1) whatever the history (it copied the whole history per id before: 0.5 s per
    new person after a million)."""

    def __init__(self, seed: Optional[int] = None, remember: int = 1_000_000) -> None:
        if isinstance(remember, bool) or not isinstance(remember, int) or not 1 <= remember <= MAX_CODE // 2:
            raise InputValueError(f"remember: expected an integer in 1..{MAX_CODE // 2}, got {remember!r}")
        self._rng = random.Random(seed)
        self._issued: set[str] = set()
        self._order: deque = deque()  # the remembered ids, oldest first
        self.remember = remember

    def new(self, taken: Iterable[str] = ()) -> str:
        taken = taken if isinstance(taken, (set, frozenset, dict)) else set(taken)
        if len(taken) > MAX_CODE // 2:
            raise InputValueError("person id space exhausted")
        while True:  # at most half the space is excluded: ~2 draws on average
            s = "".join(self._rng.choice(ID_ALPHABET) for _ in range(ID_LENGTH))
            if s not in self._issued and s not in taken:
                break
        self._issued.add(s)
        self._order.append(s)
        if len(self._order) > self.remember:
            self._issued.discard(self._order.popleft())
        return s


#: Upper bound of the nodes' and the pipeline's ``max_persons`` (persons tracked at once).
MAX_TRACKED_PERSONS = 64


def person_to_evict(last_seen: Mapping[str, float], keep: Iterable[str]) -> Optional[str]:
    """The tracked id seen longest ago (smallest ``last_seen`` value) that is not in ``keep``
    (the ids of the frame at hand), or None if every tracked id is in ``keep``: whom a new
    person replaces when ``max_persons`` are tracked (ids are never reused, so without a
    bound a stream of new ids grows the per-person state until it times out)."""
    keep = set(keep)
    old = [p for p in last_seen if p not in keep]
    return min(old, key=lambda p: last_seen[p]) if old else None


#: a person is forgotten only when missing from at least this many frames (and forget_after_s)
FORGET_MIN_FRAMES = 3


class PersonRoster:
    """The persons a per-person stage keeps state for, bounded and aged by frames and stamps
    (the pipeline, the contact and scene-contact nodes share it).

    ``max_persons``: at most this many at once. A new person takes the place of the one seen
    longest ago, by frame index (stamps may jump), never of a person of the frame at hand;
    when every place is taken by the frame's own persons it is not admitted.
    ``forget_after_s`` [s]: a person is forgotten once the frame stamps have moved more than
    this from its last frame, in either direction (stamps going back: a bag loop), and only
    once it has been missing from :data:`FORGET_MIN_FRAMES` frames (one stray stamp forgets
    nobody). Per frame: :meth:`begin_frame`, :meth:`admit` each person, :meth:`seen` those
    processed, then :meth:`forget`."""

    def __init__(self, max_persons: int, forget_after_s: float) -> None:
        self.max_persons, self.forget_after_s = int(max_persons), float(forget_after_s)
        self.frame = 0                                  # index of the current frame
        self._last_frame: dict[str, int] = {}           # person -> index of its last frame
        self._last_stamp: dict[str, Optional[int]] = {}  # person -> stamp [ns] of its last frame

    def __contains__(self, pid: str) -> bool:
        return pid in self._last_frame

    def __len__(self) -> int:
        return len(self._last_frame)

    def __iter__(self):
        return iter(list(self._last_frame))

    def begin_frame(self) -> None:
        self.frame += 1

    def admit(self, pid: str, frame_ids: Iterable[str]) -> tuple[bool, Optional[str]]:
        """Whether ``pid`` (a person of the current frame, whose ids are ``frame_ids``) may be
        tracked, and the person it evicted to get a place (removed here; None if none).
        An admitted person counts as seen in this frame."""
        victim = None
        if pid not in self._last_frame and len(self._last_frame) >= self.max_persons:
            victim = person_to_evict(self._last_frame, frame_ids)
            if victim is None:
                return False, None
            self.remove(victim)
        self._last_frame[pid] = self.frame
        self._last_stamp.setdefault(pid, None)
        return True, victim

    def seen(self, pid: str, stamp_ns: int) -> None:
        """``pid`` was processed in the current frame, stamped ``stamp_ns`` [ns]."""
        self._last_frame[pid] = self.frame
        self._last_stamp[pid] = int(stamp_ns)

    def forget(self, stamp_ns: int) -> list[str]:
        """Remove and return the persons to forget at the current frame, stamped ``stamp_ns``."""
        limit = self.forget_after_s * 1e9
        gone = [p for p, f in self._last_frame.items() if self.frame - f >= FORGET_MIN_FRAMES
                and (self._last_stamp[p] is None or abs(int(stamp_ns) - self._last_stamp[p]) > limit)]
        for p in gone:
            self.remove(p)
        return gone

    def remove(self, pid: str) -> None:
        self._last_frame.pop(pid, None)
        self._last_stamp.pop(pid, None)
