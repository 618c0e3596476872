"""`mocap-play BAG`: replay a rosbag2 recording (MCAP / sqlite3) onto the ROS graph with /clock.

    mocap-play bench/data/bags/demo_stand_sway --rate 1.0 --remap /mocap/keypoints:=/other
(On full ROS installs `ros2 bag play --clock` does the same.) Exit code 0 = played, 1 = nothing
was published, 2 = a bad argument or bag, 3 = played, but the bag is damaged (the reader's
storage errors, printed as warnings: messages may be lost), 130 / 143 = stopped by SIGINT
(Ctrl-C) / SIGTERM.
"""
from __future__ import annotations

import signal
import sys

from .cli import ToolParser


def main(argv: list[str] | None = None) -> int:
    ap = ToolParser(prog="mocap-play", description=__doc__.splitlines()[0])
    ap.add_argument("bag", help="rosbag2 folder or .mcap/.db3 file")
    ap.add_argument("--rate", type=float, default=1.0,
                    help="speed factor (>= 0.01); <= 0 = as fast as possible")
    ap.add_argument("--remap", action="append", default=[], help="/from:=/to (repeatable)")
    ap.add_argument("--topics", nargs="+", help="only these topics")
    ap.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    ap.add_argument("--delay", type=float, default=1.0, help="wait [s] before the first message "
                    "so subscribers can match (default 1.0)")
    args = ap.parse_args(argv)
    import rclpy

    from ..bag.player import BagPlayer, parse_remaps
    from ..core.errors import MocapError
    try:
        remap = parse_remaps(args.remap)  # before any ROS set-up: a clear error, exit 2
    except MocapError as exc:
        print(f"mocap-play: error: {exc}", file=sys.stderr)
        return 2
    from ..launch_config import use_node_environment
    # the nodes' Fast DDS profile (large-data transport), unless the environment names one:
    # without it, 640x480 images to a node in another process were lost (22 of 60)
    use_node_environment()
    rclpy.init(args=[])  # not sys.argv: --remap is this tool's option, not a ROS remap rule
    node = rclpy.create_node("mocap_bag_player")
    terminated = []
    try:
        player = BagPlayer(node, args.bag, rate=args.rate, remap=remap,
                           topics=args.topics, publish_clock=not args.no_clock,
                           start_delay_s=args.delay)

        def on_sigterm(signum, frame):  # stop between two messages (rclpy's own handler would
            terminated.append(signum)   # invalidate the context under the next publish)
            player.stop()
        signal.signal(signal.SIGTERM, on_sigterm)
        print(f"playing {args.bag} at rate {args.rate:g}" + (" (as fast as possible)" if args.rate <= 0 else ""),
              flush=True)
        stats = player.play()
    except MocapError as exc:  # BagError too
        print(f"mocap-play: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if terminated:
        print(f"mocap-play: stopped by SIGTERM after {sum(stats.published.values())} messages", file=sys.stderr)
        return 143
    for topic, n in sorted(stats.published.items()):
        print(f"{topic}: {n} messages")
    s = stats.summary
    print(f"played {stats.bag_span_s:.2f} s of bag in {stats.wall_s:.2f} s; skipped "
          f"{s.total_skipped if s else 0} messages")
    for err in (s.errors if s else []):  # e.g. an interrupted recording read up to its end
        print(f"mocap-play: warning: {err}", file=sys.stderr)
    if not sum(stats.published.values()):
        print("mocap-play: error: nothing was published", file=sys.stderr)
        return 1
    return 3 if (s and s.errors) else 0


if __name__ == "__main__":
    sys.exit(main())
