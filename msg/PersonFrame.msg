# One person in one processed camera frame: every stage output of mocap_nodes' pipeline
# (mocap_nodes.core.pipeline.PersonState). Written by offline processing (mocap-process)
# into MCAP with this definition embedded; not a live topic type (rosidl cannot build it
# here). World frame: z up, floor z = 0. Configurations follow pinocchio: q (42) =
# [x y z [m], quaternion x y z w (body -> world), 35 joint angles [rad] in joint_names
# order]; v (41) = [linear [m/s] and angular [rad/s] velocity of the body frame body_<id>
# expressed in body_<id>, 35 joint rates [rad/s]]. NaN = not available.
# Contact points in the order l_heel, l_forefoot, r_heel, r_forefoot.

std_msgs/Header header                 # stamp = camera image stamp; frame_id = world frame
string person_id                       # REP-155 5-letter id
string[] joint_names                   # the 35 hinge joint names (suffixed _<id>)

# Stage I: kinematic fit
bool fit_valid
float64[] q_kin                        # (42) filtered kinematic configuration
float64[] qd_kin                       # (41) its velocity
float64 fit_reprojection_px            # confidence-weighted mean reprojection error [px]
float64 fit_ik_m                       # confidence-weighted mean root-relative 3D error [m]
float64 fit_input_scale                # scale applied to the metric 3D input [m/m]
float64[16] t_world_cam                # camera pose used, row-major 4x4 [m]

# Stage II: contacts
string contact_source                  # "node" (contact estimator) or "geometric" (fallback rule)
float64[4] contact_probability         # per contact point, 0..1
bool[4] contact_flag                   # per contact point decision
bool[4] sole_observed                  # per contact point: its landmark confident and inside the image
                                       # (all false: no foot observed, the legs are the model's guess)
bool stationary                        # motion state: root (nearly) still

# Stage III: physics
float64[] q_phys                       # (42) physics configuration
float64[] qd_phys                      # (41) physics velocity
float64[] tau_joint                    # (35) joint torques [N m], joint_names order
float64[6] root_residual_wrench        # free-flyer torque entries: force [N], moment [N m], body frame
float64[3] root_residual_force_world   # the residual force in the world frame [N]
float64 root_residual_bw_pct           # |residual force| / body weight [%]
float64[12] contact_force_world        # (4 x 3, row-major) force per contact point, world [N]
float64[6] foot_force_world            # (2 x 3) left, right foot force, world [N]
bool[4] contact_active                 # contacts used by the physics (refined mask)
float64[3] com_world                   # centre of mass [m]
float64[3] cop_world                   # centre of pressure on the floor [m] (NaN without force)
float64[] support_polygon_xy           # (K x 2, row-major) base-of-support hull, world x y [m]
bool balanced                          # CoM projection inside the base of support
bool pose_corrected                    # Stage III pose correction applied this frame
string solver_status                   # "ok" or what failed
string fallback                        # "" or hold | passthrough | reinit
