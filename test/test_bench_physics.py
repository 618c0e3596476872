"""bench.physics force figures on hand-made forces (no simulation), and run_pipeline's load hook."""
import math

import numpy as np

import bench.physics as bp
from bench.physics import force_metrics


def _record(T=40, mass=70.0):
    bw = mass * 9.81
    gt = np.zeros((T, 2, 3))
    gt[:, 0, 2] = 0.55 * bw
    gt[:, 1, 2] = 0.45 * bw
    return {"foot_force_world": gt, "mass_kg": mass}, gt, bw


def test_swapped_split_costs_per_foot_not_body_total():
    record, gt, bw = _record()
    pred = gt[:, ::-1].copy()                      # the feet's loads swapped, the total exact
    run = {"foot_force": pred, "foot_force_raw": pred, "root_residual": np.zeros((len(gt), 6)),
           "root_residual_published": np.zeros((len(gt), 6))}
    m = force_metrics(run, record)
    assert math.isclose(m["grf_vertical_rmse_bw_pct"], 10.0, rel_tol=1e-9)   # |0.55 - 0.45| BW
    assert m["grf_body_vertical_rmse_bw_pct"] < 1e-9
    assert m["grf_body_rmse_bw_pct"] < 1e-9
    assert m["root_residual_bw_pct"] == 0.0


def test_body_total_error_and_non_finite_frames_left_out():
    record, gt, bw = _record()
    pred = gt.copy()
    pred[:, :, 2] += 0.05 * bw                     # each foot +5 % BW: the body total +10 % BW
    pred[3] = np.nan                               # a passthrough frame without forces
    rr = np.zeros((len(gt), 6))
    rr[:, 2] = 0.02 * bw
    run = {"foot_force": pred, "foot_force_raw": pred, "root_residual": rr, "root_residual_published": rr}
    m = force_metrics(run, record)
    assert math.isclose(m["grf_vertical_rmse_bw_pct"], 5.0, rel_tol=1e-9)
    assert math.isclose(m["grf_body_vertical_rmse_bw_pct"], 10.0, rel_tol=1e-9)
    assert math.isclose(m["root_residual_bw_pct"], 2.0, rel_tol=1e-9)


def test_root_residual_moment_raw_and_published():
    record, gt, bw = _record()
    rr = np.zeros((len(gt), 6))
    rr[:, 3] = 0.3 * bw                            # 0.3 BW x 1 m about the body x axis
    pub = rr * 0.5
    pub[0] = np.nan                                # a fallback frame
    run = {"foot_force": gt, "foot_force_raw": gt, "root_residual": rr, "root_residual_published": pub}
    m = force_metrics(run, record)
    assert math.isclose(m["root_residual_moment_pct_bw_m"], 30.0, rel_tol=1e-9)
    assert math.isclose(m["root_residual_moment_published_pct_bw_m"], 15.0, rel_tol=1e-9)
    assert m["root_residual_bw_pct"] == 0.0
    assert m["root_residual_published_bw_pct"] == 0.0


def test_joint_torque_rmse_all_and_legs():
    record, gt, bw = _record()
    names = ["l_hip_flexion_x", "l_knee_flexion_x", "neck_flexion_x", "l_ankle_flexion_x"]
    tau_gt = np.zeros((len(gt), 6 + len(names)))
    tau_gt[:, 6:] = [10.0, -20.0, 3.0, 5.0]
    pred = tau_gt[:, 6:].copy()
    pred[:, 0] += 4.0                              # hip off by 4 N m
    pred[:, 2] += 8.0                              # neck off by 8 N m (not a leg joint)
    pred[5] = np.nan                               # a fallback frame
    record["tau"] = tau_gt
    run = {"foot_force": gt, "foot_force_raw": gt, "root_residual": np.zeros((len(gt), 6)),
           "root_residual_published": np.zeros((len(gt), 6)), "tau_joint": pred, "joint_names": names}
    m = force_metrics(run, record)
    assert math.isclose(m["joint_torque_rmse_Nm"], math.sqrt((16 + 64) / 4), rel_tol=1e-9)
    assert math.isclose(m["leg_torque_rmse_Nm"], math.sqrt(16 / 3), rel_tol=1e-9)
    assert math.isclose(m["leg_torque_gt_rms_Nm"], math.sqrt((100 + 400 + 25) / 3), rel_tol=1e-9)


def test_run_pipeline_applies_the_loads_of_on_frame_to_the_next_frame():
    """run_pipeline's on_frame hook: its return value is the next frame's Stage III hand load
    (the mass node -> physics node loop of bench.mass's pipeline_fused_loop)."""
    from bench.monocular import CameraRig, kinematic_record
    from mocap_nodes.core.body_model import build_body
    from mocap_nodes.core.physics import held_object_load
    body = build_body(1.70, 70.0, "zxcvb")
    rec = kinematic_record(np.tile(body.neutral_q(), (40, 1)), 30.0, body, person_id="zxcvb")
    seen = []

    def on_frame(i, st):
        seen.append((i, st is not None))
        return held_object_load(5.0, [True, False]) if i >= 19 else None

    run = bp.run_pipeline(rec, CameraRig.for_record(rec), 0, learned=False, on_frame=on_frame)
    assert [i for i, _ in seen] == list(range(40)) and all(ok for _, ok in seen)
    # frames 20..39 got the load (the first 0.5 s the pipeline passes the fit through: no load)
    assert run["physics_counters"]["hand_load_frames"] == 20


def test_runner_prints_means_and_scalars_as_tables():
    from bench.run import format_table
    text = format_table({"mean": {"a": {"x_mm": 1.23456, "n": 3}, "b": {"x_mm": None}},
                         "fps": 30.5, "note": "ok", "scenarios": {"s": {"a": {"x_mm": 9}}}})
    lines = text.splitlines()
    assert lines[0].split() == ["mean", "a", "b"]
    assert lines[1].split() == ["n", "3", "-"] and lines[2].split() == ["x_mm", "1.235", "-"]
    assert lines[-2].split() == ["fps", "30.5"] and lines[-1].split() == ["note", "ok"] and "scenarios" not in text


def test_run_pipeline_reports_the_body_each_frame_was_fitted_with_and_bone_errors():
    """bench.bones: with the bone calibration the run lists the rebuilt body from its frame
    on; bone_errors scores a body against the simulated one."""
    from bench.bones import bone_errors
    from bench.monocular import CameraRig, kinematic_record
    from mocap_nodes.core.body_model import build_body
    from mocap_nodes.core.kinematic_fit import FitParams
    from synthetic import swaying_q
    truth = build_body(1.70, 70.0, "zxcvb", {"thigh": 1.08, "shank": 1.08})
    rec = kinematic_record(swaying_q(truth, 30), 30.0, truth, person_id="zxcvb")
    rig = CameraRig.for_record(rec)
    plain = bp.run_pipeline(rec, rig, 0, learned=False)
    cal = bp.run_pipeline(rec, rig, 0, learned=False, fit=FitParams(calibrate_bone_lengths=True,
                                                                    bone_calibration_frames=10))
    assert len(plain["bodies"]) == 1 and plain["bodies"][0][0] == 0
    assert len(cal["bodies"]) == 2 and cal["bodies"][1][0] == 9  # rebuilt in the 10th fitted frame
    e_plain, e_cal = bone_errors(plain["bodies"][-1][1], truth), bone_errors(cal["bodies"][-1][1], truth)
    assert e_plain["bone_err_by_segment_pct"]["thigh"] < -2.0          # de Leva's thighs are too short
    # (this run's keypoints carry the benchmark's noise over only 10 frames: no accuracy claim here,
    # the core tests and the study measure that)
    assert math.isfinite(e_cal["bone_err_pct"]) and cal["bodies"][1][1].params.proportions
    assert bone_errors(truth, truth)["bone_err_pct"] == 0.0


def test_feet_out_of_view_study_camera_sees_the_upper_body_only():
    """bench.feet_out_of_view's close camera: no sole landmark, every face and shoulder
    landmark in the image; the pipeline then marks every frame "no foot observed" and passes
    the fit through (by default), or simulates with its balance rules paused."""
    from bench.feet_out_of_view import evaluate_view, upper_body_rig
    from bench.monocular import CameraRig, kinematic_record
    from mocap_nodes.core.body_model import build_body
    body = build_body(1.70, 70.0, "zxcvb")
    rec = kinematic_record(np.tile(body.neutral_q(), (30, 1)), 30.0, body, person_id="zxcvb")
    rec["foot_force_world"] = _record(30)[1]  # the forces only feed the figures, not the checks
    rig = upper_body_rig(rec)
    cam, X = rig["frontal"], np.asarray(rec["landmarks_world"])
    inside = cam.in_image(cam.project(X))
    assert not inside[:, 27:33].any() and inside[:, 0:13].all()
    np.testing.assert_allclose(rig.side.T_cam_world, CameraRig.for_record(rec).side.T_cam_world)
    close = evaluate_view(rec, rig, 0)
    assert close["soles_in_image_pct"] == 0.0 and close["no_foot_observed_pct"] == 100.0
    assert close["passthrough_pct"] > 50.0 and close["upper_body_mpjpe_mm"] == close["upper_body_mpjpe_fit_mm"]
    simulated = evaluate_view(rec, rig, 0, {"unobserved_feet_passthrough_s": None})
    assert simulated["passthrough_pct"] == 0.0 and simulated["feet_unobserved"] > 0
    assert simulated["lean_prior_updates"] == 0
    full = evaluate_view(rec, CameraRig.for_record(rec), 0)
    assert full["soles_in_image_pct"] == 100.0 and full["no_foot_observed_pct"] == 0.0
