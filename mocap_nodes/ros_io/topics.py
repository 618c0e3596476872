"""Names of the per-person topics: REP-155's ``<bodies prefix>/<person id>/<name>``."""
from __future__ import annotations

#: REP-155 namespace of the per-person topics (every node's ``bodies_prefix`` default)
BODIES_PREFIX = "/humans/bodies"
#: a valid person id, for checking the per-person topic names at start-up
EXAMPLE_PERSON_ID = "abcde"


def person_topic(prefix: str, person_id: str, name: str) -> str:
    """``<prefix>/<id>/<name>``, e.g. ``/humans/bodies/abcde/joint_states``; a trailing ``/``
    of ``prefix`` is ignored (``/humans/bodies/`` is the same prefix)."""
    return f"{prefix.rstrip('/')}/{person_id}/{name}"


def is_latched_topic(topic: str) -> bool:
    """Whether ``topic`` is one the package publishes transient-local (latched): the
    per-person ``urdf`` (what a recorder subscribes and a player replays it with)."""
    return topic.endswith("/urdf")
