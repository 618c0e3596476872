"""mocap_nodes: physically plausible monocular human motion capture as ROS 2 nodes.

`mocap_nodes.core` holds the pure algorithms (no ROS import); `mocap_nodes.nodes` the thin
rclpy nodes; `mocap_nodes.ros_io` the message <-> dataclass conversions.
"""
import os as _os

__version__ = "0.1.0"

# OpenCV's limit on decoded image size, read once when the library loads: set here, before any
# module of the package imports cv2 (core.keypoints.image.MAX_IMAGE_PIXELS; PNG / JPEG are
# also sized from their headers there). A value the user set wins.
_os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", "50000000")
