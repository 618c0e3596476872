<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mocap_nodes</name>
  <version>0.1.0</version>
  <description>
    Physically plausible monocular human motion capture for robots: keypoints, foot and body
    contacts, joint states with ground-reaction-force and joint-torque estimates, scene-contact
    maps and hand-object mass cues from one RGB camera (PhysCap, Neural PhysCap, HULC, MACS).
  </description>
  <maintainer email="mocap-nodes@example.org">mocap_nodes maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <!-- launch/mocap.launch.py and the package's share directory -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- optional (logged and skipped without it): the physics node's TF of the root pose and the
       camera; the scene node's lookup of the scene cloud's pose -->
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-transforms3d</exec_depend>
  <!-- pinocchio (with coal), casadi (with daqp / qpOASES), onnxruntime, rosbags, mcap, mujoco, onnx,
       scikit-image, ai-edge-litert (model conversion and its check): pip at the versions of
       requirements.lock, or rosdep keys such as ros-${ROS_DISTRO}-pinocchio where available -->
  <exec_depend>pinocchio</exec_depend>
  <exec_depend condition="$ROS_VERSION == 2">robot_state_publisher</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
