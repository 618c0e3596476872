"""Stamps and headers of ROS messages: integer nanoseconds (the core's stamps) <->
builtin_interfaces/Time, and std_msgs/Header from a stamp and a frame."""
from __future__ import annotations

from builtin_interfaces.msg import Time
from std_msgs.msg import Header

from ..core.types import ns_to_sec_nanosec, stamp_to_ns

__all__ = ["ns_to_stamp", "stamp_to_ns", "stamped_header"]


#: builtin_interfaces/Time's seconds are int32: stamps from 1901 to January 2038
MAX_STAMP_SEC = 2**31 - 1


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time; InputValueError for a time its int32
    seconds cannot hold (it would wrap, or not serialise)."""
    sec, nanosec = ns_to_sec_nanosec(ns)
    if not -MAX_STAMP_SEC - 1 <= sec <= MAX_STAMP_SEC:
        from ..core.errors import InputValueError
        raise InputValueError(f"stamp {ns} ns: beyond a ROS time's int32 seconds (1901 .. 2038)")
    return Time(sec=sec, nanosec=nanosec)


def stamped_header(stamp_ns: int, frame_id: str) -> Header:
    """std_msgs/Header of stamp ``stamp_ns`` [ns] in frame ``frame_id``."""
    return Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)
