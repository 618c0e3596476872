"""REP-155 style short person ids: 5 lowercase letters, and their integer wire code.

The keypoint PointCloud2 carries the id in a UINT32 field ``person`` as the base-26 value
of the string (``'a'`` = 0 ... ``'z'`` = 25, most significant letter first), so
``"aaaaa"`` -> 0 and ``"zzzzz"`` -> 26**5 - 1 = 11 881 375 (< 2**32).
"""
from __future__ import annotations

import random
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
    """Random short ids from a seeded :class:`random.Random`; never repeats an id it issued
    (until the 26**5 space is exhausted) and avoids any ids passed as ``taken``."""

    def __init__(self, seed: Optional[int] = None) -> None:
        self._rng = random.Random(seed)
        self._issued: set[str] = set()

    def new(self, taken: Iterable[str] = ()) -> str:
        avoid = self._issued | set(taken)
        if len(avoid) > MAX_CODE:
            raise InputValueError("person id space exhausted")
        while True:
            s = "".join(self._rng.choice(ID_ALPHABET) for _ in range(ID_LENGTH))
            if s not in avoid:
                self._issued.add(s)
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
