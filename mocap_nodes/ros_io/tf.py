"""tf2_msgs/TFMessage (rclpy or rosbags objects: the fields are read by name) ->
:class:`mocap_nodes.core.tf_tree.TransformTree`."""
from __future__ import annotations

from ..core.tf_tree import TransformTree
from ..core.types import stamp_to_ns
from .physics import transform_msg_to_matrix

__all__ = ["add_tf_message"]


def add_tf_message(tree: TransformTree, msg, static: bool = False) -> int:
    """Add every transform of a TFMessage (``/tf``; ``static`` for ``/tf_static``) to
    ``tree``; returns how many. InputValueError for a non-finite or non-rigid transform."""
    n = 0
    for t in msg.transforms:
        stamp_ns = stamp_to_ns(t.header.stamp)
        tree.add(t.header.frame_id, t.child_frame_id, stamp_ns, transform_msg_to_matrix(t), static)
        n += 1
    return n
