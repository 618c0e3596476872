"""Replay a rosbag2 recording (MCAP or sqlite3) onto the ROS graph (issue 7).

``ros2 bag play`` is not installable as a wheel; on full ROS installs it can be used
instead. This player publishes every message of the bag on its topic (after remapping) with
the same type, paced by the bag's log time divided by ``rate`` (``rate <= 0`` = as fast as
possible), and publishes ``/clock`` (rosgraph_msgs/Clock) with the bag time before each
message so nodes running with ``use_sim_time`` follow the recording.

Publishers are RELIABLE / VOLATILE with a deep queue: RELIABLE publishers match both
reliable and best-effort (sensor-data QoS) subscribers.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Iterable, Optional

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSCompatibility, QoSProfile, ReliabilityPolicy, qos_check_compatible
from rosgraph_msgs.msg import Clock

from ..core.errors import ParameterError
from ..ros_io.stamps import ns_to_stamp
from ..ros_io.topics import is_latched_topic
from .io import BagReader, BagSummary, resolve_msg_class

#: slowest replay factor (a bag second in 100 s): below it a replay never ends in practice
MIN_RATE = 0.01
#: longest wait [s] before the first message
MAX_START_DELAY_S = 3600.0
#: how long a replay waits after its start delay for subscribers being discovered [s]
MATCH_WAIT_S = 5.0


def check_remaps(remaps: dict) -> dict:
    """``remaps`` ({from: to}) unchanged, or ParameterError naming the first entry whose
    topic names are not valid ROS topic names (what ``create_publisher`` would refuse)."""
    from ..launch_config import topic_name_error
    for src, dst in remaps.items():
        for name in (src, dst):
            why = topic_name_error(name)
            if why:
                raise ParameterError(f"remap {src}:={dst}: {name!r} is not a valid topic name ({why})")
    return remaps


def check_rate(rate: float) -> float:
    """The replay factor ``rate``, or ParameterError: <= 0 (as fast as possible) or a finite
    factor >= :data:`MIN_RATE`."""
    rate = float(rate)
    if not (math.isfinite(rate) and (rate <= 0.0 or rate >= MIN_RATE)):
        raise ParameterError(f"rate: expected <= 0 (as fast as possible) or a finite factor >= {MIN_RATE:g}, "
                             f"got {rate}")
    return rate


def parse_remaps(remaps: Iterable[str]) -> dict[str, str]:
    """``['/a:=/b', ...]`` -> ``{'/a': '/b'}``; a malformed entry or an invalid topic name
    raises ParameterError."""
    out = {}
    for r in remaps:
        src, sep, dst = str(r).partition(":=")
        if not sep or not src or not dst:
            raise ParameterError(f"remap must look like /from:=/to, got {r!r}")
        out[src] = dst
    return check_remaps(out)


@dataclass
class PlayStats:
    """What a replay published: messages per topic, the bag read summary, wall time [s]."""
    published: dict = field(default_factory=dict)
    wall_s: float = 0.0
    bag_span_s: float = 0.0
    summary: Optional[BagSummary] = None
    #: output topics that had no subscriber when the replay began (warned)
    unsubscribed: list = field(default_factory=list)


class BagPlayer:
    """Publishes a bag through ``node`` (which the caller spins or not: publishing needs no
    spinning). ``play()`` blocks; ``start()`` runs it in a thread (an exception that ends it
    is kept in ``error``), ``stop()`` ends it.

    The constructor opens the bag: an unreadable bag is a BagError, an invalid remap topic
    name or a requested topic (``topics``) that the bag does not have a ParameterError; a
    remap of a topic the bag does not have is warned (it does nothing)."""

    def __init__(self, node: Node, path: str, *, rate: float = 1.0, remap: Optional[dict] = None,
                 topics: Optional[Iterable[str]] = None, publish_clock: bool = True,
                 start_delay_s: float = 0.0, qos_depth: int = 100):
        check_rate(rate)
        if not (math.isfinite(start_delay_s) and 0.0 <= start_delay_s <= MAX_START_DELAY_S):
            raise ParameterError(f"start delay: expected 0..{MAX_START_DELAY_S:g} s, got {start_delay_s}")
        self.node, self.path, self.rate = node, str(path), float(rate)
        self.remap = check_remaps(dict(remap or {}))
        self.reader = BagReader(path, topics)
        # open the bag now: an unreadable bag or a topic it does not have is an error here,
        # not in the replay thread
        self._types = self.reader.topic_types()
        if topics is not None:
            missing = sorted(set(topics) - set(self._types))
            if missing:
                raise ParameterError(f"topics {missing} are not in bag {self.path}; it has "
                                     f"{sorted(self._types)}")
        unknown = sorted(set(self.remap) - set(self._types))
        if unknown:
            node.get_logger().warning(f"remapped topics {unknown} are not in bag {self.path} "
                                      f"(it has {sorted(self._types)}): those remaps do nothing")
        # one output topic, one type (a ROS topic has one): two bag topics remapped onto one
        # name, a topic recorded with two types, or a topic onto /clock is refused here
        outputs: dict[str, set] = {}
        for topic, msgtype in self.reader.connection_types():
            if topics is None or topic in topics:
                outputs.setdefault(self.remap.get(topic, topic), set()).add(msgtype)
        for out_topic, types in sorted(outputs.items()):
            if len(types) > 1:
                raise ParameterError(f"bag {self.path}: output topic {out_topic} would carry {sorted(types)}; "
                                     "a topic has one type (check the remaps, or select topics)")
            if publish_clock and out_topic == "/clock":
                raise ParameterError(f"bag {self.path}: a bag topic would be published on /clock, which the "
                                     "player publishes itself (remap it, or use --no-clock)")
        self.publish_clock = publish_clock
        self.start_delay_s = float(start_delay_s)
        self._qos = QoSProfile(depth=int(qos_depth), reliability=ReliabilityPolicy.RELIABLE)
        self._latched_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._pubs = {}
        self._clock_pub = node.create_publisher(Clock, "/clock", 10) if publish_clock else None
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.stats = PlayStats()
        #: the exception that ended a :meth:`start` replay thread (None: none)
        self.error: Optional[BaseException] = None

    def _publisher(self, topic: str, msg_class):
        """(publisher, output topic) of bag ``topic`` (remapped), created on first use."""
        out_topic = self.remap.get(topic, topic)
        pub = self._pubs.get(out_topic)
        if pub is None:  # a latched topic (urdf) as its publisher offered it: late subscribers get it
            qos = self._latched_qos if is_latched_topic(out_topic) else self._qos
            pub = self.node.create_publisher(msg_class, out_topic, qos)
            self._pubs[out_topic] = pub
        return pub, out_topic

    def _create_publishers(self) -> None:
        """Every topic's publisher before the start delay (as ``ros2 bag play`` does), so that
        subscribers in other processes can discover them during the delay instead of missing
        the first messages; topics without a message class are left to :meth:`_publisher`."""
        for topic, msgtype in self._types.items():
            if self.reader.topics is not None and topic not in self.reader.topics:
                continue
            cls = resolve_msg_class(msgtype)
            if cls is not None:
                self._publisher(topic, cls)

    def _wait_for_matches(self) -> None:
        """After the start delay: wait (at most :data:`MATCH_WAIT_S`) for publishers whose
        topic has a subscriber on the graph that has not matched yet (discovery still going
        on: on a loaded machine the first 1.5 s of images were lost without a word), then
        warn about topics without any subscriber (their messages are published anyway and
        lost until one appears, as with ``ros2 bag play``)."""
        end = time.monotonic() + MATCH_WAIT_S
        while not self._stop.is_set():
            pending = [t for t, p in self._pubs.items()
                       if p.get_subscription_count() < self._compatible_subscribers(t, p)]
            if not pending or time.monotonic() >= end:
                break
            self._stop.wait(0.05)
        none = sorted(t for t, p in self._pubs.items() if p.get_subscription_count() == 0)
        self.stats.unsubscribed = none
        if none:  # INFO: a bag often holds topics no node of the graph reads
            self.node.get_logger().info(f"no subscriber on {', '.join(none)} as the replay begins: their messages "
                                        "go to no one until one appears")

    def _compatible_subscribers(self, topic: str, pub) -> int:
        """Subscriptions to ``topic`` on the graph whose QoS can match ``pub``'s (another
        durability or reliability never matches: not waited for)."""
        try:
            infos = self.node.get_subscriptions_info_by_topic(topic)
        except Exception:  # noqa: BLE001 - the graph changed during the query
            return 0
        offered = pub.qos_profile
        return sum(qos_check_compatible(offered, i.qos_profile)[0] != QoSCompatibility.ERROR for i in infos)

    def play(self) -> PlayStats:
        """Publish the whole bag (or until stop()); returns the statistics."""
        t_wall0 = time.perf_counter()
        self._create_publishers()
        if self.start_delay_s > 0:
            self._stop.wait(self.start_delay_s)
        self._wait_for_matches()
        t_bag0 = None
        t_start = time.perf_counter()
        for topic, stamp_ns, msg in self.reader:
            if self._stop.is_set():
                break
            if t_bag0 is None:
                t_bag0 = stamp_ns
            if self.rate > 0:
                due = t_start + (stamp_ns - t_bag0) * 1e-9 / self.rate
                delay = due - time.perf_counter()
                if delay > 0 and self._stop.wait(delay):
                    break
            if self._clock_pub is not None:
                self._clock_pub.publish(Clock(clock=ns_to_stamp(stamp_ns)))
            pub, out_topic = self._publisher(topic, type(msg))
            pub.publish(msg)
            self.stats.published[out_topic] = self.stats.published.get(out_topic, 0) + 1
            self.stats.bag_span_s = (stamp_ns - t_bag0) * 1e-9
        self.stats.wall_s = time.perf_counter() - t_wall0
        self.stats.summary = self.reader.summary
        return self.stats

    def _play_in_thread(self) -> None:
        try:
            self.play()
        except BaseException as exc:  # noqa: BLE001 - kept for the caller (error), not lost in the thread
            self.error = exc

    def start(self) -> None:
        """Run :meth:`play` in a thread; an exception that ends it is kept in :attr:`error`."""
        self.error = None
        self._thread = threading.Thread(target=self._play_in_thread, name="bag_player", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout: Optional[float] = None) -> bool:
        """Wait for the replay thread; True when it finished."""
        if self._thread is None:
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()
