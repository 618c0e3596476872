"""Offline processing of bags without a ROS graph (``mocap-process``): the frame loop
(:mod:`.processor`), the standard output messages as the physics node publishes them
(:mod:`mocap_nodes.ros_io.physics`), the rich per-frame records of ``msg/`` (:mod:`.records`), the HTML report
with inline SVG plots (:mod:`.report`), reading outputs back and scoring them against a
scenario ground truth (:mod:`.readback`), a stderr progress bar (:mod:`.progress`)."""
