"""core.pipeline: the per-camera pipeline (fit -> contacts -> physics) without ROS."""
from __future__ import annotations

import numpy as np
import pytest

from bench.monocular import CameraRig, MonocularErrorModel, kinematic_record
from mocap_nodes.core.body_model import build_body
from mocap_nodes.core.errors import InputValueError, ParameterError
from mocap_nodes.core.pipeline import FootWrenches, MocapPipeline, PipelineConfig
from mocap_nodes.core.types import KeypointFrame
from synthetic import swaying_q

PID = "qwert"


@pytest.fixture(scope="module")
def data():
    body = build_body(1.70, 70.0, PID)
    q = np.tile(body.neutral_q(), (40, 1))
    rec = kinematic_record(q, 30.0, body, person_id=PID)
    cam = CameraRig.for_record(rec)["frontal"]
    obs = MonocularErrorModel.zero().apply(rec, cam, seed=0)
    stamps = 10**18 + np.arange(40) * 33_333_333
    return body, rec, cam, obs.keypoint_frames(stamps, person_id=PID)


def _pipe(cam, **kw):
    return MocapPipeline(PipelineConfig(ground_mode="transform", T_world_cam=cam.T_world_cam, **kw))


def test_static_person_is_tracked_and_supported(data):
    body, rec, cam, frames = data
    pipe = _pipe(cam)
    outs = [pipe.process(fr, cam.intrinsics) for fr in frames]
    assert all(len(o.persons) == 1 and o.stamp_ns == fr.stamp_ns for o, fr in zip(outs, frames))
    last = outs[-1].persons[0]
    assert last.contacts_source == "geometric" and pipe.counters["geometric_contacts"] == 40
    assert last.fit.valid
    # noise-free standing: the fitted root is at the true root, physics carries the weight
    assert np.linalg.norm(last.fit.q[:3] - rec["q"][-1, :3]) < 0.03
    fz = np.array([o.persons[0].physics.foot_force_world_N[:, 2].sum() for o in outs[-10:]])
    assert np.all(np.abs(fz - 70 * 9.81) < 0.15 * 70 * 9.81), fz
    assert pipe.persons[PID].timing["frames"] == 40


def test_stage3_steady_timing_leaves_out_the_warm_up(data, monkeypatch):
    """``timing["physics_steady_*"]`` (the benchmarks' "after warm-up" Stage III speed) counts
    the simulation steps after the person's first STAGE3_WARMUP_STEPS, no passthrough frames
    of the contact warm-up."""
    import mocap_nodes.core.pipeline as pipeline_module
    monkeypatch.setattr(pipeline_module, "STAGE3_WARMUP_STEPS", 10)
    _, _, cam, frames = data
    pipe = _pipe(cam)
    outs = [pipe.process(fr, cam.intrinsics) for fr in frames[:40]]
    stepped = sum(o.persons[0].physics.fallback != "passthrough" for o in outs)
    tm = pipe.persons[PID].timing
    assert 0 < stepped < 40                       # some passthrough frames: the contact warm-up
    assert tm["physics_steady_frames"] == stepped - 10
    assert 0.0 < tm["physics_steady_s"] < tm["physics_s"]


def test_warm_up_leaves_no_person_and_changes_no_result(data):
    """warm_up() only loads what the first person needs: no person, no counter, the same
    outputs as without it."""
    _, _, cam, frames = data
    warm, cold = _pipe(cam), _pipe(cam)
    before = dict(warm.counters)
    warm.warm_up()
    assert warm.counters == before and not warm.persons
    for fr in frames[:5]:
        a, b = warm.process(fr, cam.intrinsics), cold.process(fr, cam.intrinsics)
        np.testing.assert_array_equal(a.persons[0].physics.q, b.persons[0].physics.q)
    assert set(warm.persons) == {PID} and warm.counters["persons"] == 1


def test_without_intrinsics_nothing_is_fitted(data):
    _, _, cam, frames = data
    pipe = _pipe(cam)
    out = pipe.process(frames[0], None)
    assert out.persons == [] and pipe.counters["no_intrinsics"] == 1


def test_stamp_backwards_restarts_the_fit(data):
    """One frame older than the last (reordered) or repeated: skipped (stamp_out_of_order), the
    fit and the simulation go on; two in a row (a bag loop): the fit restarts."""
    _, _, cam, frames = data
    pipe = _pipe(cam, contact_warmup_s=0.0)  # physics from the first frame
    for fr in frames[:5] + [frames[2]] + [frames[5], frames[5]] + frames[6:8]:   # reordered; repeated
        out = pipe.process(fr, cam.intrinsics)
    assert pipe.counters["stamp_out_of_order"] == 2 and pipe.counters["stamp_backwards"] == 0
    assert pipe.persons[PID].physics.counters.get("reinit_stamp_backwards", 0) == 0
    assert out.persons[0].physics.solver_status == "ok"
    assert pipe.process(frames[3], cam.intrinsics).persons == []            # a bag loop: held back once,
    assert len(pipe.process(frames[4], cam.intrinsics).persons) == 1         # then the fit restarts
    assert pipe.counters["stamp_out_of_order"] == 3 and pipe.counters["stamp_backwards"] == 1
    assert pipe.persons[PID].physics.counters["reinit_stamp_backwards"] >= 1


def _glitched(frame, ahead_s: float):
    import copy
    out = copy.deepcopy(frame)
    out.stamp_ns += int(ahead_s * 1e9)
    return out


def test_a_frame_stamped_far_ahead_leaves_the_person_state_alone(data):
    """One frame stamped an hour ahead (a clock glitch) is processed on its own (a fresh
    fit, published) and the next frame, back on the timeline, goes on exactly as if the
    glitched frame had been lost: no restart, the same outputs."""
    _, _, cam, frames = data
    pipe, ref = _pipe(cam, contact_warmup_s=0.0), _pipe(cam, contact_warmup_s=0.0)
    for fr in frames[:9]:
        pipe.process(fr, cam.intrinsics)
        ref.process(fr, cam.intrinsics)
    import copy
    far = _glitched(frames[9], 3600.0)
    newcomer = copy.deepcopy(far.persons[0])
    newcomer.person_id = "zzzzz"
    far.persons.append(newcomer)  # first seen in the far frame: waits for the next one
    out = pipe.process(far, cam.intrinsics)
    glitch = out.persons
    assert len(glitch) == 1 and glitch[0].fit.valid and glitch[0].fit.reinitialised
    assert pipe.counters["stamp_ahead"] == 1 and pipe.counters["stamp_ahead_new_person"] == 1
    assert out.skipped["zzzzz"][0] == "stamp_ahead" and "zzzzz" not in pipe.persons
    assert "zzzzz" not in pipe._bodies and "zzzzz" not in pipe.roster
    for fr in frames[10:14]:
        a, b = pipe.process(fr, cam.intrinsics).persons[0], ref.process(fr, cam.intrinsics).persons[0]
        np.testing.assert_array_equal(a.fit.q, b.fit.q)
        np.testing.assert_array_equal(a.physics.q, b.physics.q)
        assert a.physics.solver_status == "ok" and a.physics.fallback is None
    assert pipe.counters["stamp_backwards"] == pipe.counters["stamp_out_of_order"] == 0
    ph = pipe.persons[PID].physics.counters
    assert ph.get("reinit_time_jump", 0) == ph.get("reinit_stamp_backwards", 0) == 0
    assert pipe.persons[PID].fitter.calibration == ref.persons[PID].fitter.calibration


def test_an_occluded_person_returns_with_one_restart_and_a_sparse_stream_is_no_jump(data):
    """A person missing from frames that go on (occluded for 1 s: empty frames) comes back
    with one restart of its own pipeline (the stream did not jump: no frame apart); frames
    1 s apart (a sparse stream) all go to the person's pipeline."""
    import dataclasses
    _, _, cam, frames = data
    pipe = _pipe(cam, contact_warmup_s=0.0)
    for fr in frames[:8]:
        pipe.process(fr, cam.intrinsics)
    last = frames[7].stamp_ns
    for k in range(1, 31):  # 1 s of frames without the person
        pipe.process(KeypointFrame(last + k * 33_333_333, frames[0].frame_id, []), cam.intrinsics)
    back = [dataclasses.replace(fr, stamp_ns=fr.stamp_ns + 31 * 33_333_333) for fr in frames[8:11]]
    outs = [pipe.process(fr, cam.intrinsics).persons for fr in back]
    assert all(len(o) == 1 for o in outs) and pipe.counters["stamp_ahead"] == 0
    assert pipe.persons[PID].physics.counters["reinit_time_jump"] == 1
    assert outs[0][0].physics.fallback is not None and outs[1][0].physics.fallback is None
    sparse = _pipe(cam, contact_warmup_s=0.0)
    for k, fr in enumerate(frames[:6]):
        out = sparse.process(dataclasses.replace(fr, stamp_ns=frames[0].stamp_ns + k * 10**9), cam.intrinsics)
        assert len(out.persons) == 1
    assert sparse.counters["stamp_ahead"] == 0 and sparse.persons[PID].physics.counters["reinit_time_jump"] == 5


def test_a_frame_stamped_far_ahead_does_not_stop_the_floor_estimate(data):
    """ground_mode auto: a frame an hour ahead is processed apart and neither feeds the floor
    estimator nor moves its update clock (before, updates waited for the stream to reach
    that stamp); a bag loop back in time makes an update due at once."""
    _, _, cam, frames = data
    pipe = MocapPipeline(PipelineConfig(ground_mode="auto", auto_update_period_s=0.2))
    for fr in frames[:9]:
        pipe.process(fr, cam.intrinsics, _contacts_for(fr, valid=True))
    before = pipe._last_ground_update_ns
    n_points = pipe.ground_estimator.n_points
    glitch = _glitched(frames[9], 3600.0)
    pipe.process(glitch, cam.intrinsics, _contacts_for(glitch, valid=True))
    assert pipe._last_ground_update_ns == before and pipe.ground_estimator.n_points == n_points
    pipe.process(frames[10], cam.intrinsics, _contacts_for(frames[10], valid=True))
    assert pipe.ground_estimator.n_points > n_points > 0
    for fr in frames[11:20]:
        pipe.process(fr, cam.intrinsics, _contacts_for(fr, valid=True))
    assert pipe._last_ground_update_ns > before            # updates go on at the frames' stamps
    updates, clock = pipe.counters["ground_updates"], pipe._last_ground_update_ns
    pipe._maybe_update_ground(clock - 33_333_333)          # one late frame: nothing (no physics restart)
    assert pipe._last_ground_update_ns == clock and pipe.counters["ground_updates"] == updates
    pipe._maybe_update_ground(frames[0].stamp_ns)          # more than a period back (a bag loop): due
    assert pipe._last_ground_update_ns == frames[0].stamp_ns


def test_a_time_jump_restarts_the_person_at_the_second_frame(data):
    """Frames stamped far ahead that go on from each other (a real time jump: a paused
    camera): the first is processed on its own, the second restarts the person's own fit and
    simulation there (its input-scale calibration kept), the third goes on from it."""
    _, _, cam, frames = data
    pipe = _pipe(cam, contact_warmup_s=0.0)
    for fr in frames[:9]:
        pipe.process(fr, cam.intrinsics)
    scale = pipe.persons[PID].fitter.calibration.scale
    outs = [pipe.process(_glitched(fr, 5.0), cam.intrinsics).persons for fr in frames[9:13]]
    assert all(len(o) == 1 and o[0].fit.valid for o in outs)
    assert pipe.counters["stamp_ahead"] == 1 and pipe.counters["stamp_backwards"] == 0
    assert outs[1][0].physics.fallback is not None and outs[2][0].physics.fallback is None
    assert pipe.persons[PID].physics.counters["reinit_time_jump"] == 1
    assert pipe.persons[PID].fitter.calibration.scale == scale
    assert outs[3][0].physics.fallback is None


def test_unseen_person_is_forgotten(data):
    _, _, cam, frames = data
    pipe = _pipe(cam, forget_after_s=0.5)
    pipe.process(frames[0], cam.intrinsics)
    assert PID in pipe.persons
    # one stray frame stamped an hour ahead, without the person: nobody is forgotten
    pipe.process(KeypointFrame(frames[0].stamp_ns + 3600 * 10**9, frames[0].frame_id, []), cam.intrinsics)
    assert PID in pipe.persons
    pipe.process(frames[1], cam.intrinsics)                    # back on the timeline
    for k in range(3):                                         # then unseen for 1 s and 3 frames
        assert PID in pipe.persons
        pipe.process(KeypointFrame(frames[1].stamp_ns + 10**9 + k, frames[0].frame_id, []), cam.intrinsics)
    assert PID not in pipe.persons and pipe.counters["forgotten"] == 1


def _contacts_for(frame, valid):
    from mocap_nodes.core.contacts import ContactEstimate
    return {PID: ContactEstimate(frame.stamp_ns, PID, np.ones(4), np.ones(4, bool), 1.0, True, valid)}


def test_physics_waits_for_the_first_valid_contacts(data):
    """Until the contact node's first valid estimate (window filling), within
    contact_warmup_s, Stage III passes the fit through; then it simulates."""
    _, _, cam, frames = data
    pipe = _pipe(cam)
    outs = [pipe.process(fr, cam.intrinsics, _contacts_for(fr, valid=i >= 5)) for i, fr in enumerate(frames[:12])]
    ph = [o.persons[0].physics for o in outs]
    assert all(p.fallback == "passthrough" and p.solver_status == "waiting for contacts" for p in ph[:5])
    for o, p in zip(outs[:5], ph[:5]):
        np.testing.assert_allclose(p.q, o.persons[0].fit.q)
    assert ph[5].fallback == "reinit" and all(p.fallback is None and p.solver_status == "ok" for p in ph[6:])
    assert pipe.counters["contact_warmup_frames"] == 5
    # the fit's first frames float above the floor: Stage III starts on it
    assert pipe.persons[PID].physics.contact_heights(ph[5].q)[0].min() < 0.005


def test_contact_warmup_restarts_with_the_fit(data):
    """Stamps going backwards (a bag loop: its first frame is held back, the second restarts)
    restart the fit and the contact node's window: Stage III waits again for valid contacts; a
    valid estimate on that frame means no wait."""
    _, _, cam, frames = data
    pipe = _pipe(cam)
    for i, fr in enumerate(frames[:10]):
        pipe.process(fr, cam.intrinsics, _contacts_for(fr, valid=i >= 2))
    assert pipe.counters["contact_warmup_frames"] == 2
    outs = [pipe.process(fr, cam.intrinsics, _contacts_for(fr, valid=i >= 3)) for i, fr in enumerate(frames[:7])]
    assert outs[0].persons == [] and pipe.counters["stamp_out_of_order"] == 1
    ph = [o.persons[0].physics for o in outs[1:]]
    assert pipe.counters["stamp_backwards"] == 1 and pipe.counters["contact_warmup_frames"] == 4
    assert [p.solver_status == "waiting for contacts" for p in ph] == [True] * 2 + [False] * 4
    for fr in frames[:3]:  # loop again, contacts valid throughout: no waiting
        pipe.process(fr, cam.intrinsics, _contacts_for(fr, valid=True))
    assert pipe.counters["stamp_backwards"] == 2 and pipe.counters["contact_warmup_frames"] == 4


def test_an_interrupted_contact_stream_is_bridged_by_the_last_estimate_then_geometric(data):
    """Once the person has had contact estimates, frames without one reuse the last for up
    to contact_hold_s (source "held"; the person stays supported), then the geometric rule
    takes over; all of them are flagged contacts_interrupted. contact_hold_s 0: geometric at
    once (the old behaviour)."""
    import copy
    from mocap_nodes.core.contacts import ContactEstimate
    _, _, cam, frames = data
    def moving(fr):  # the estimate says "not stationary": the short hold
        return {PID: ContactEstimate(fr.stamp_ns, PID, np.ones(4), np.ones(4, bool), 0.0, False, True)}
    # 30 fps: 6 frames within 0.2 s; standing still (stationary, the root within 5 cm): all
    # 12 within contact_hold_stationary_s; contact_hold_s 0: none either way
    for hold_s, n_held, est in ((0.2, 6, moving), (0.2, 12, lambda fr: _contacts_for(fr, valid=True)),
                                (0.0, 0, moving), (0.0, 0, lambda fr: _contacts_for(fr, valid=True))):
        pipe = _pipe(cam, contact_hold_s=hold_s)
        outs = [pipe.process(fr, cam.intrinsics, est(fr)) for fr in frames[:20]]
        outs += [pipe.process(fr, cam.intrinsics) for fr in frames[20:32]]  # the stream stops
        outs += [pipe.process(fr, cam.intrinsics, est(fr)) for fr in frames[32:]]
        st = [o.persons[0] for o in outs]
        want = ["node"] * 20 + ["held"] * n_held + ["geometric"] * (12 - n_held) + ["node"] * 8
        assert [s.contacts_source for s in st] == want
        assert [s.contacts_interrupted for s in st] == [False] * 20 + [True] * 12 + [False] * 8
        assert pipe.counters["contacts_held"] == n_held
        for s in st[20:20 + n_held]:
            assert s.contacts.stamp_ns == s.stamp_ns and s.contacts.contact.all()
            fz = s.physics.foot_force_world_N[:, 2].sum()
            assert abs(fz - 70 * 9.81) < 0.2 * 70 * 9.81  # still standing on both feet
    # never across a frame gap Stage III restarts on (max_gap_s 0.5 s), whatever the hold
    pipe = _pipe(cam, contact_hold_s=2.0)
    for fr in frames[:10]:
        pipe.process(fr, cam.intrinsics, _contacts_for(fr, valid=True))
    late = copy.deepcopy(frames[10])
    late.stamp_ns = frames[9].stamp_ns + 800_000_000  # 0.8 s later
    st = pipe.process(late, cam.intrinsics).persons[0]
    assert st.contacts_source != "held" and st.contacts_interrupted
    later = copy.deepcopy(frames[11])
    later.stamp_ns = late.stamp_ns + 33_333_333
    st = pipe.process(later, cam.intrinsics).persons[0]  # still none after the gap: still interrupted
    assert st.contacts_source != "held" and st.contacts_interrupted
    # a stamp before the last estimate (a bag loop) is never bridged with it
    pipe = _pipe(cam)
    for fr in frames[10:20]:
        pipe.process(fr, cam.intrinsics, _contacts_for(fr, valid=True))
    for fr in frames[:2]:
        out = pipe.process(fr, cam.intrinsics)
    assert out.persons[0].contacts_source == "geometric" and pipe.counters["contacts_held"] == 0
    assert isinstance(out.persons[0].contacts, ContactEstimate)


def test_contact_warmup_is_bounded_and_can_be_off(data):
    """Without any valid contact estimate the geometric rule takes over after
    contact_warmup_s; with 0 it is used from the first frame."""
    _, _, cam, frames = data
    pipe = _pipe(cam, contact_warmup_s=0.18)   # frames 0-5 at 30 fps
    ph = [pipe.process(fr, cam.intrinsics).persons[0].physics for fr in frames[:10]]
    assert [p.solver_status == "waiting for contacts" for p in ph] == [True] * 6 + [False] * 4
    assert pipe.counters["contact_warmup_frames"] == 6 and ph[-1].solver_status == "ok"
    pipe = _pipe(cam, contact_warmup_s=0.0)
    ph = [pipe.process(fr, cam.intrinsics).persons[0].physics for fr in frames[:3]]
    assert ph[0].fallback == "reinit" and pipe.counters["contact_warmup_frames"] == 0


def test_bad_config():
    with pytest.raises(ParameterError, match="contact_warmup_s"):
        PipelineConfig(contact_warmup_s=-1.0).validated()
    with pytest.raises(ParameterError):
        PipelineConfig(ground_mode="transform").validated()
    with pytest.raises(ParameterError):
        PipelineConfig(ground_mode="upside_down").validated()
    with pytest.raises(ParameterError):
        PipelineConfig(forget_after_s=0.0).validated()


@pytest.mark.parametrize("kw, match", [
    ({"height_m": -1.0}, "height_m"), ({"height_m": float("nan")}, "height_m"), ({"height_m": 3.5}, "height_m"),
    ({"mass_kg": float("nan")}, "mass_kg"), ({"mass_kg": 0.0}, "mass_kg"), ({"mass_kg": 1e4}, "mass_kg"),
    ({"camera_height_m": float("nan")}, "camera_height_m"), ({"camera_height_m": -1.0}, "camera_height_m"),
    ({"camera_pitch_rad": 2.0}, "camera_pitch_rad"), ({"camera_roll_rad": float("inf")}, "camera_roll_rad"),
    ({"camera_height_m": "high"}, "camera_height_m: expected a number"),
    ({"ground_mode": "auto", "camera_height_m": 0.0}, "camera_height_m"),
    ({"forget_after_s": "x"}, "forget_after_s: expected a number"),
    ({"auto_min_confidence": "x"}, "auto_min_confidence: expected a number"),
    ({"contact_warmup_s": None}, "contact_warmup_s: expected a number"),
])
def test_bad_subject_and_camera_config(kw, match):
    """The subject and the camera pose are checked up front, with their own names (not per
    frame, and not as the ground plane's 'height_m')."""
    with pytest.raises(ParameterError, match=match) as exc:
        PipelineConfig(**kw).validated()
    if match.startswith("camera"):
        assert str(exc.value).startswith("camera_")


def test_transform_mode_ignores_the_height_pitch_fields():
    T = np.eye(4)
    T[2, 3] = 1.2
    PipelineConfig(ground_mode="transform", T_world_cam=T, camera_height_m=float("nan")).validated()


def test_foot_wrenches_standing():
    body = build_body()
    fw = FootWrenches(body)
    f = np.zeros((4, 3))
    f[:, 2] = 100.0
    w = fw.compute(body.neutral_q(), f)
    np.testing.assert_allclose(w[:, 2], 200.0)           # both points of each foot
    np.testing.assert_allclose(w[:, :2], 0.0, atol=1e-9)
    # heel behind and forefoot ahead of the ankle by different amounts: a net moment about y
    assert abs(w[0, 4]) > 1.0 and np.allclose(w[0, 3:], w[1, 3:])


def test_scene_root_correction_accounts_for_an_adopted_scale():
    """The scene stage fitted the 1.70 m model (root at cam + u) and found the person 1.1 x
    taller (root at cam + 1.1 u): its correction is 0.1 u. A pipeline already rebuilt at 1.1 x
    fits the root at cam + 1.1 u and must not add the correction again."""
    from mocap_nodes.core.pipeline import SceneInput, corrected_root
    cam = np.array([0.0, -3.0, 1.3])
    u = np.array([0.2, 3.0, -0.4])
    corr = 0.1 * u
    np.testing.assert_allclose(corrected_root(cam + u, corr, cam, 1.0), cam + 1.1 * u)
    np.testing.assert_allclose(corrected_root(cam + 1.1 * u, corr, cam, 1.1), cam + 1.1 * u)
    import pytest as _pt
    from mocap_nodes.core.errors import InputValueError
    with _pt.raises(InputValueError):
        SceneInput(scale_ratio=0.0).check()
    with _pt.raises(InputValueError):
        SceneInput(points_world_m=np.zeros((2, 3)), link_frames=("a",)).check()
    with _pt.raises(InputValueError, match="frame names"):
        SceneInput(points_world_m=np.zeros((1, 3)), body_normals_world=np.zeros((1, 3)), signed_distance_m=[0.0],
                   probability=[1.0], link_frames=(5,)).check()
    with _pt.raises(InputValueError, match="scale_ratio"):
        SceneInput(scale_ratio="x").check()


def test_implausible_scene_root_corrections_are_refused(data):
    """A correction that moves the root further than the monocular depth error can be, or
    puts it under the floor, is not applied (counted); a plausible one is."""
    from mocap_nodes.core.balance import FloorPlane
    from mocap_nodes.core.pipeline import SceneInput, plausible_root_correction
    cam, floor = np.array([0.0, -3.0, 1.3]), FloorPlane()
    root = np.array([0.0, 0.0, 0.9])                        # 3.02 m from the camera: limit 1.51 m
    assert plausible_root_correction(root, root + [0.0, 1.45, 0.0], cam, floor)
    assert not plausible_root_correction(root, root + [0.0, 1.6, 0.0], cam, floor)
    near = np.array([0.0, -2.0, 0.9])                       # 1.08 m away: at least 1 m
    assert plausible_root_correction(near, near + [0.0, 0.95, 0.0], cam, floor)
    far = np.array([0.0, 7.0, 0.9])                         # 10 m away: limit 5 m (a scale 1.3 x the model)
    assert plausible_root_correction(far, far + [0.0, 4.5, 0.0], cam, floor)
    assert not plausible_root_correction(far, far + [0.0, 5.5, 0.0], cam, floor)
    assert not plausible_root_correction(root, root + [0.0, 0.0, -0.95], cam, floor)  # under the floor
    assert not plausible_root_correction(root, root + [np.nan, 0.0, 0.0], cam, floor)
    _, _, cam_rig, frames = data
    for corr, applied in (((0.0, 0.0, -2.0), False), ((4.5, 0.0, 0.0), False), ((0.05, 0.0, 0.0), True)):
        pipe = _pipe(cam_rig)
        outs = [pipe.process(fr, cam_rig.intrinsics, scene={PID: SceneInput(root_correction_world_m=np.array(corr))})
                for fr in frames[:5]]
        ref = _pipe(cam_rig)
        plain = [ref.process(fr, cam_rig.intrinsics) for fr in frames[:5]]
        moved = outs[-1].persons[0].physics.q[:3] - plain[-1].persons[0].physics.q[:3]
        assert pipe.counters["scene_correction_refused"] == (0 if applied else 5)
        assert pipe.counters["scene_corrections"] == (5 if applied else 0)
        assert np.linalg.norm(moved) < (0.1 if applied else 1e-9)


def test_set_subject_rebuilds_the_person():
    from mocap_nodes.core.errors import ParameterError
    pipe = MocapPipeline(PipelineConfig(height_m=1.7, mass_kg=70.0))
    b = pipe.set_subject("abcde", 1.87)
    assert pipe.body_for("abcde") is b and abs(b.params.height_m - 1.87) < 1e-12
    assert pipe.counters["subject_changes"] == 1
    import pytest as _pt
    with _pt.raises(ParameterError):
        pipe.set_subject("abcde", -1.0)


def test_ground_status_reports_the_floor_in_use(data, monkeypatch):
    """ground_status(): parameters (confidence 1); auto: the initial guess (confidence 0,
    with the estimator's reason while it has no plane), then the adopted estimate."""
    from mocap_nodes.core.ground_plane import GroundPlane, GroundPlaneEstimate
    _, _, cam, frames = data
    g = _pipe(cam).ground_status()
    assert g["mode"] == "transform" and g["source"] == "parameters" and g["confidence"] == 1.0
    assert g["camera_height_m"] == pytest.approx(cam.T_world_cam[2, 3])
    assert g["latest_estimate_confidence"] is None
    pipe = MocapPipeline(PipelineConfig(ground_mode="auto", camera_height_m=1.0, camera_pitch_rad=0.0))
    for fr in frames[:5]:
        pipe.process(fr, cam.intrinsics)
    g = pipe.ground_status()
    assert g["source"] == "initial guess" and g["confidence"] == 0.0 and g["camera_height_m"] == 1.0
    assert g["latest_estimate_confidence"] == 0.0 and g["latest_estimate_reason"]  # e.g. too few points
    truth = GroundPlane.from_transform(cam.T_world_cam)
    truth.confidence = 0.8
    monkeypatch.setattr(pipe.ground_estimator, "estimate",
                        lambda up_hint_cam=None: GroundPlaneEstimate(plane=truth, confidence=0.8, n_points=100))
    for fr in frames[5:]:
        pipe.process(fr, cam.intrinsics)
    g = pipe.ground_status()
    assert g["source"] == "estimated" and g["confidence"] == 0.8 and g["latest_estimate_reason"] is None
    assert g["camera_height_m"] == pytest.approx(cam.T_world_cam[2, 3]) and pipe.counters["ground_updates"] >= 1


def _corrupt(kp, rng):
    """One seeded corruption of a person's keypoints (the inputs a broken upstream node or
    a hand-written publisher can produce)."""
    from dataclasses import replace
    uv, c, rel = kp.uv_px.copy(), kp.confidence.copy(), kp.xyz_rel_cam_m.copy()
    k = int(rng.integers(9))
    idx = rng.choice(33, size=int(rng.integers(1, 34)), replace=False)
    if k == 0:
        uv[idx] = np.nan
    elif k == 1:
        rel[idx] = np.inf
    elif k == 2:
        c[:] = 0.0                               # confidence collapse
    elif k == 3:
        uv[idx] *= 1e9                           # absurd pixels
    elif k == 4:
        rel[idx] *= 1e6                          # absurd metric landmarks
    elif k == 5:
        c[idx] = rng.choice([-1.0, 2.0, np.nan])  # confidences out of range
    elif k == 6:
        return replace(kp, uv_px=uv[:17])        # wrong size
    elif k == 7:
        rel[:] = 0.0                             # degenerate: every landmark at the hip
    else:
        uv[:] = uv[0]                            # every pixel on one point
    return replace(kp, uv_px=uv, confidence=c, xyz_rel_cam_m=rel)


def test_random_bad_input_never_raises_and_good_frames_recover(data):
    """Seeded corruptions, stamp jumps and stamps going backwards between good frames:
    process() never raises, every output is finite or passed through / held, malformed
    persons are counted, and good frames after the storm are tracked again."""
    _, _, cam, frames = data
    rng = np.random.default_rng(7)
    pipe = _pipe(cam, contact_warmup_s=0.0)
    stamp = frames[0].stamp_ns
    n_bad_shape_or_value = 0
    for i in range(120):
        fr = frames[i % len(frames)]
        stamp += int(rng.choice([33_333_333, 33_333_333, 5 * 10**9, -10**8]))
        kp = fr.persons[0]
        if rng.random() < 0.5:
            kp = _corrupt(kp, rng)
            try:
                kp.validate()
                kp.check_metric_extent()
            except (ValueError, IndexError):
                n_bad_shape_or_value += 1
        out = pipe.process(KeypointFrame(stamp, fr.frame_id, [kp]), cam.intrinsics)
        for st in out.persons:
            ph = st.physics
            # finite, or the documented NaN of a hold before the physics ever started
            assert np.all(np.isfinite(ph.q)) or (ph.fallback == "hold" and np.all(np.isnan(ph.q)))
            assert not st.fit.valid or np.all(np.isfinite(st.fit.q))
            forces = (ph.tau_joint_Nm, ph.foot_force_world_N, ph.root_residual_wrench)
            assert ph.fallback is not None or all(np.all(np.isfinite(f)) for f in forces)
    assert n_bad_shape_or_value > 0 and pipe.counters["bad_person"] == n_bad_shape_or_value
    for fr in frames[:10]:
        stamp += 33_333_333
        out = pipe.process(KeypointFrame(stamp, fr.frame_id, fr.persons), cam.intrinsics)
    st = out.persons[0]
    assert st.fit.valid and st.physics.fallback is None and st.physics.solver_status == "ok"


def test_tracked_persons_are_bounded(data):
    """A stream of new ids (ids are never reused) keeps at most max_persons tracked: a new one
    takes the place of the one seen longest ago; more new ones in one frame than there is
    room for are skipped, the tracked ones keep their state."""
    import copy
    from mocap_nodes.core.errors import ParameterError
    _, _, cam, frames = data
    pipe = _pipe(cam, max_persons=3)

    def frame(k, ids):
        fr = copy.deepcopy(frames[k])
        fr.persons = [copy.deepcopy(fr.persons[0]) for _ in ids]
        for p, pid in zip(fr.persons, ids):
            p.person_id = pid
        return fr

    pipe.process(frame(0, ["aaaaa", "bbbbb"]), cam.intrinsics)
    pipe.process(frame(1, ["ccccc"]), cam.intrinsics)
    out = pipe.process(frame(2, ["ddddd", "eeeee"]), cam.intrinsics)   # evicts aaaaa and bbbbb
    assert sorted(pipe.persons) == ["ccccc", "ddddd", "eeeee"] and pipe.counters["evicted"] == 2
    assert [st.person_id for st in out.persons] == ["ddddd", "eeeee"]
    out = pipe.process(frame(3, ["fffff", "ggggg", "hhhhh", "iiiii"]), cam.intrinsics)
    assert [st.person_id for st in out.persons] == ["fffff", "ggggg", "hhhhh"]
    assert pipe.counters["too_many_persons"] == 1 and len(pipe.persons) == 3
    assert out.skipped == {"iiiii": ("too_many_persons", "no place among max_persons")}
    # new ids listed before the tracked ones: no tracked person of the frame makes room
    kept = {pid: pipe.persons[pid] for pid in pipe.persons}
    out = pipe.process(frame(4, ["jjjjj", "fffff", "ggggg", "hhhhh"]), cam.intrinsics)
    assert [st.person_id for st in out.persons] == ["fffff", "ggggg", "hhhhh"]
    assert all(pipe.persons[pid] is kept[pid] for pid in kept) and pipe.counters["too_many_persons"] == 2
    # stamps go back by a minute (a bag loop): the persons of the later timeline are forgotten
    # at once, and the eviction order is the order of the frames, not of the stamps
    for k in range(3):                                     # (forgotten after 3 frames without them)
        back = frame(5 + k, ["kkkkk"])
        back.stamp_ns = frames[0].stamp_ns - 60 * 10 ** 9 + k * 33_333_333
        pipe.process(back, cam.intrinsics)
    assert sorted(pipe.persons) == ["kkkkk"]
    two = _pipe(cam, max_persons=2)
    for ids, dt_s in ((["aaaaa"], 2.0), (["bbbbb"], 0.0), (["ccccc"], 0.033)):   # stamps back by 2 s
        fr = frame(0, ids)
        fr.stamp_ns = frames[0].stamp_ns + int(dt_s * 1e9)
        two.process(fr, cam.intrinsics)
    assert sorted(two.persons) == ["bbbbb", "ccccc"]     # aaaaa was seen in an earlier frame
    for bad in (0, 65, 2.5, True):
        with pytest.raises(ParameterError, match="max_persons"):
            PipelineConfig(max_persons=bad).validated()


def test_one_bad_person_or_contact_costs_only_itself(data):
    """A person id the body model refuses, a duplicated id, a malformed contact estimate or a
    list where an array belongs: counted, the others of the frame are processed."""
    import copy
    from mocap_nodes.core.contacts import ContactEstimate
    _, _, cam, frames = data
    pipe = _pipe(cam, contact_warmup_s=0.0)
    for fr in frames[:5]:
        pipe.process(fr, cam.intrinsics)
    fr = copy.deepcopy(frames[5])
    bad_id, twin, listy = (copy.deepcopy(fr.persons[0]) for _ in range(3))
    bad_id.person_id = "p-1"
    listy.person_id, listy.xyz_cam_m = "other", np.zeros((33, 3)).tolist()
    fr.persons += [bad_id, twin, listy]
    out = pipe.process(fr, cam.intrinsics)
    assert [st.person_id for st in out.persons] == [PID]
    assert pipe.counters["bad_person"] == 2 and pipe.counters["duplicate_person"] == 1
    assert {pid: kind for pid, (kind, _) in out.skipped.items()} == {"p-1": "bad_person", "other": "bad_person"}
    malformed = (ContactEstimate(0, PID, np.ones(4), np.ones(3, bool), 1.0, True, True),     # wrong size
                 ContactEstimate(0, PID, [1.0, 1.0, 1.0, 1.0], [True] * 4, 1.0, True, True),  # lists: fine
                 ContactEstimate(0, PID, np.full(4, np.nan), np.ones(4, bool), 1.0, True, True))
    for k, ce in enumerate(malformed):
        fr = frames[6 + k]
        out = pipe.process(fr, cam.intrinsics, contacts={PID: ce})
        assert len(out.persons) == 1
    assert pipe.counters["bad_contact_input"] == 2
    assert out.persons[0].contacts_source == "geometric"
    # the id twice, the first copy bad: the good one is processed and the id not "skipped"
    fr2 = copy.deepcopy(frames[9])
    bad_twin = copy.deepcopy(fr2.persons[0])
    bad_twin.confidence = np.full(33, np.nan)
    fr2.persons.insert(0, bad_twin)
    out = pipe.process(fr2, cam.intrinsics)
    assert [st.person_id for st in out.persons] == [PID] and PID not in out.skipped


def test_a_collapsed_detection_is_a_bad_person(data):
    """Every landmark at one pixel, or the hip-relative 3D all zero (a detector or driver
    failure): refused as bad keypoints (counted ``bad_person``), the person's state is kept and
    its next good frame goes on where it was."""
    import copy
    _, _, cam, frames = data
    pipe = _pipe(cam, contact_warmup_s=0.0)
    for fr in frames[:6]:
        pipe.process(fr, cam.intrinsics)
    root = pipe.process(frames[6], cam.intrinsics).persons[0].physics.q[:3].copy()
    for k, field in enumerate(("uv_px", "xyz_rel_cam_m")):
        fr = copy.deepcopy(frames[7 + k])
        p = fr.persons[0]
        arr = getattr(p, field)
        arr[:] = arr[0] if field == "uv_px" else 0.0
        with pytest.raises(InputValueError, match="collapsed detection"):
            p.validate() if field == "uv_px" else p.check_metric_extent()
        assert pipe.process(fr, cam.intrinsics).persons == []
        assert pipe.counters["bad_person"] == k + 1
    st = pipe.process(frames[9], cam.intrinsics).persons[0]
    assert st.physics.solver_status == "ok" and np.linalg.norm(st.physics.q[:3] - root) < 0.05
    p = copy.deepcopy(frames[9].persons[0])             # a person far away: a few px tall, fine
    p.uv_px[:] = p.uv_px[0] + (p.uv_px - p.uv_px[0]) * (4.0 / np.ptp(p.uv_px[:, 1]))
    p.validate()


def test_a_refused_camera_pose_changes_nothing(data):
    _, _, cam, frames = data
    pipe = _pipe(cam, contact_warmup_s=0.0)
    for fr in frames[:3]:
        pipe.process(fr, cam.intrinsics)
    below = cam.T_world_cam.copy()
    below[2, 3] = -1.0                                   # rigid, but under the floor
    with pytest.raises(ParameterError, match="above the floor"):
        pipe.process(frames[3], cam.intrinsics, T_world_cam=below)
    np.testing.assert_array_equal(pipe.T_world_cam, cam.T_world_cam)
    st = pipe.process(frames[4], cam.intrinsics).persons[0]
    assert st.T_world_cam[2, 3] == pytest.approx(cam.T_world_cam[2, 3]) and st.physics.solver_status == "ok"


def test_stamps_a_float_cannot_tell_apart_count_as_repeated(data):
    # 1 ns apart near 1e18 ns: the same float seconds; a repeated frame (held back once, then a
    # restart), not a StampError
    _, _, cam, frames = data
    pipe = _pipe(cam)
    pipe.process(frames[0], cam.intrinsics)
    again = KeypointFrame(frames[0].stamp_ns + 1, frames[0].frame_id, frames[0].persons)
    assert pipe.process(again, cam.intrinsics).persons == [] and pipe.counters["stamp_out_of_order"] == 1
    again2 = KeypointFrame(frames[0].stamp_ns + 2, frames[0].frame_id, frames[0].persons)
    assert len(pipe.process(again2, cam.intrinsics).persons) == 1
    assert pipe.counters["stamp_backwards"] == 1


def test_two_people_are_tracked_independently(data):
    """Two persons in one camera: each keeps its own fit, contacts and physics (no cross-talk:
    each root where that person stands, each carrying its own weight); one walking out of the
    view is forgotten while the other goes on unchanged."""
    body, rec, cam, frames = data
    other = "asdfg"
    q_b = np.array(rec["q"], float).copy()
    q_b[:, 1] += 0.8                                  # 0.8 m to the side of the first person
    rec_b = kinematic_record(q_b, 30.0, build_body(1.70, 70.0, other), person_id=other)
    frames_b = MonocularErrorModel.zero().apply(rec_b, cam, seed=1).keypoint_frames(
        [fr.stamp_ns for fr in frames], person_id=other)
    both = [KeypointFrame(a.stamp_ns, a.frame_id, list(a.persons) + list(b.persons))
            for a, b in zip(frames, frames_b)]
    pipe = _pipe(cam, forget_after_s=0.2)             # 6 frames
    solo = _pipe(cam)
    outs = [pipe.process(fr, cam.intrinsics) for fr in both[:30]]
    solo_outs = [solo.process(fr, cam.intrinsics) for fr in frames[:30]]
    assert all(sorted(p.person_id for p in o.persons) == sorted([PID, other]) for o in outs)
    last = {p.person_id: p for p in outs[-1].persons}
    for pid, q_true in ((PID, rec["q"][29]), (other, q_b[29])):
        st = last[pid]
        assert np.linalg.norm(st.fit.q[:3] - q_true[:3]) < 0.03, pid
        assert np.linalg.norm(st.physics.q[:3] - q_true[:3]) < 0.05, pid
        assert abs(st.physics.foot_force_world_N[:, 2].sum() - 70 * 9.81) < 0.15 * 70 * 9.81, pid
    # the first person's result does not depend on the second being there
    np.testing.assert_allclose(last[PID].fit.q, solo_outs[-1].persons[0].fit.q, atol=1e-9)
    np.testing.assert_allclose(last[PID].physics.q, solo_outs[-1].persons[0].physics.q, atol=1e-9)
    # the second walks out of the view: forgotten after forget_after_s, the first goes on
    for fr in frames[30:40]:
        o = pipe.process(fr, cam.intrinsics)
        assert [p.person_id for p in o.persons] == [PID]
    assert other not in pipe.persons and PID in pipe.persons and pipe.counters["forgotten"] == 1


def test_message_encoder_builds_the_wanted_topics_only(data):
    """PersonMessageEncoder.messages: ``wanted`` selects the suffixes (the physics node passes
    the topics with subscribers); None builds all of them; a selected message equals its copy
    in the full set."""
    from mocap_nodes.ros_io.physics import MARKERS_TOPIC, PersonMessageEncoder
    body, rec, cam, frames = data
    pipe = _pipe(cam)
    for fr in frames[:25]:
        out = pipe.process(fr, cam.intrinsics)
    st = out.persons[0]
    assert np.all(np.isfinite(st.physics.contact_force_world_N))  # forces: every topic applies
    enc = PersonMessageEncoder(pipe.persons[PID].body, pipe.persons[PID].fitter)
    full = dict(enc.messages(st, "mocap_world", markers=False))
    assert set(full) == {"joint_states", "root_pose", "root_twist", "joint_states_kinematic",
                         "root_pose_kinematic", "root_twist_kinematic", "physics_status", "left_foot_wrench",
                         "right_foot_wrench", "contacts", "root_residual", "scene_contact_forces",
                         "com", "cop", "base_of_support"}
    for wanted in ({"joint_states"}, {"right_foot_wrench", "cop"}, {"contacts", "base_of_support"}, set()):
        part = enc.messages(st, "mocap_world", markers=False, wanted=wanted)
        assert [s for s, _ in part] == [s for s in full if s in wanted]
        for s, msg in part:
            assert msg == full[s], s
    with_markers = enc.messages(st, "mocap_world", markers=True, wanted=set())
    assert [s for s, _ in with_markers] == [MARKERS_TOPIC]
    # the contacts cloud at the body-fixed sole points (the mass node's foot reference); the
    # foot wrenches at the forces' application points, whose centre of pressure is cop's
    # (application points moved 2 cm sideways, as unequal edge loads put them: standing
    # symmetric here, they would coincide with the sole points and test nothing)
    import dataclasses
    from mocap_nodes.ros_io.pointcloud import pointcloud2_to_array
    sole = pipe.persons[PID].fitter.contact_points_world(st.physics.q)
    app = sole + [0.0, 0.02, 0.0]
    moved = dataclasses.replace(st, physics=dataclasses.replace(st.physics, contact_point_world_m=app))
    msgs = dict(enc.messages(moved, "mocap_world", markers=False))
    cloud = pointcloud2_to_array(msgs["contacts"])
    np.testing.assert_allclose(np.stack([cloud["x"], cloud["y"], cloud["z"]], 1), sole, atol=1e-5)
    w = enc.wrenches.compute(st.physics.q, st.physics.contact_force_world_N, app)
    w_sole = enc.wrenches.compute(st.physics.q, st.physics.contact_force_world_N)
    assert np.abs(w - w_sole).max() > 1.0  # the points matter for the moment
    for side, name in enumerate(("left_foot_wrench", "right_foot_wrench")):
        m = msgs[name].wrench
        np.testing.assert_allclose([m.force.x, m.force.y, m.force.z, m.torque.x, m.torque.y, m.torque.z], w[side],
                                   atol=1e-9)


def test_a_moving_camera_with_its_pose_per_frame_keeps_the_world_pose():
    """process(..., T_world_cam=...): a camera that moves (e.g. on a robot, pose from TF) -
    the person stands still, the camera moves 0.8 m sideways after 20 frames; with each
    frame's camera pose the fitted and simulated root stay where the person stands."""
    import dataclasses
    body = build_body(1.70, 70.0, PID)
    q = np.tile(body.neutral_q(), (40, 1))
    rec = kinematic_record(q, 30.0, body, person_id=PID)
    rig = CameraRig.for_record(rec)
    stamps = 10**18 + np.arange(40) * 33_333_333
    front = rig["frontal"]
    T_moved = front.T_world_cam.copy()
    T_moved[:3, 3] += [0.0, 0.8, 0.2]                   # 0.8 m sideways, 0.2 m up, same heading
    moved = dataclasses.replace(front, name="moved", T_cam_world=np.linalg.inv(T_moved))
    views = [front] * 20 + [moved] * 20
    frames = {c.name: MonocularErrorModel.zero().apply(rec, c, seed=0).keypoint_frames(stamps, person_id=PID)
              for c in (front, moved)}
    pipe = _pipe(front)
    roots, phys = [], []
    for k, cam in enumerate(views):
        out = pipe.process(frames[cam.name][k], cam.intrinsics, T_world_cam=cam.T_world_cam)
        st = out.persons[0]
        np.testing.assert_allclose(st.T_world_cam, cam.T_world_cam)
        roots.append(st.fit.q[:3])
        phys.append(st.physics.q[:3])
    roots = np.array(roots)
    # no transient at the move: the fit keeps its world-frame state (a new floor estimate,
    # by contrast, redefines the world and moves the state with the camera)
    assert np.linalg.norm(roots[15:] - rec["q"][0, :3], axis=1).max() < 0.03
    assert np.linalg.norm(np.array(phys[15:]) - rec["q"][0, :3], axis=1).max() < 0.03
    # a per-frame pose needs ground_mode transform, and must be a rigid transform
    with pytest.raises(ParameterError, match="ground_mode"):
        MocapPipeline(PipelineConfig()).process(frames["frontal"][0], front.intrinsics, T_world_cam=front.T_world_cam)
    from mocap_nodes.core.errors import InputValueError
    with pytest.raises(InputValueError):
        pipe.process(frames["frontal"][0], front.intrinsics, T_world_cam=np.full((4, 4), np.nan))


def test_bone_calibration_rebuilds_the_body_once_and_frames_go_on():
    truth = build_body(1.70, 70.0, PID, {"thigh": 1.08, "shank": 1.08, "trunk": 0.94})
    rec = kinematic_record(swaying_q(truth, 40), 30.0, truth, person_id=PID)
    cam = CameraRig.for_record(rec)["frontal"]
    frames = MonocularErrorModel.zero().apply(rec, cam, seed=0).keypoint_frames(
        10**18 + np.arange(40) * 33_333_333, person_id=PID)
    from mocap_nodes.core.kinematic_fit import FitParams
    pipe = _pipe(cam, height_m=1.70, fit=FitParams(calibrate_bone_lengths=True, bone_calibration_frames=15))
    first = pipe.body_for(PID)
    outs = [pipe.process(fr, cam.intrinsics) for fr in frames]
    assert all(len(o.persons) == 1 and o.persons[0].fit.valid for o in outs)
    assert pipe.counters["bone_calibrations"] == 1
    body = pipe.body_for(PID)
    assert body is not first and body is pipe.persons[PID].fitter.body
    assert body.params.height_m == 1.70 and body.params.proportion["thigh"] > 1.04
    assert body.params.proportion["trunk"] < 0.98
    # physics restarted on the new body and carries the weight again (mean over the moving frames)
    fz = np.array([o.persons[0].physics.foot_force_world_N[:, 2].sum() for o in outs[-10:]])
    assert np.all(np.isfinite(fz)) and abs(np.mean(fz) - 70 * 9.81) < 0.15 * 70 * 9.81, fz
    # the calibrated body fits the truth better than de Leva's (the same frames, no calibration)
    from mocap_nodes.core.kinematic_fit import KinematicFitter
    plain = _pipe(cam, height_m=1.70)
    outs_plain = [plain.process(fr, cam.intrinsics) for fr in frames]

    def err(b, o):
        last = list(o)[-10:]
        return np.mean([np.linalg.norm(KinematicFitter(b).landmarks_world(x.persons[0].fit.q_raw)
                                       - rec["landmarks_world"][k], axis=1).mean() for k, x in last])

    e_cal, e_plain = err(body, enumerate(outs)), err(first, enumerate(outs_plain))
    assert e_cal < 0.7 * e_plain, (e_cal, e_plain)


def test_bone_calibration_without_enough_samples_keeps_the_body(data):
    from mocap_nodes.core.kinematic_fit import FitParams
    body, rec, cam, frames = data
    pipe = _pipe(cam, fit=FitParams(calibrate_bone_lengths=True, bone_calibration_frames=5, bone_min_samples=10**6))
    first = None
    for fr in frames[:12]:
        out = pipe.process(fr, cam.intrinsics)
        first = first or pipe.body_for(PID)
        assert out.persons[0].fit.valid
    assert pipe.persons[PID].fitter.calibration.proportions == {k: 1.0 for k in
                                                                pipe.persons[PID].fitter.calibration.proportions}
    assert pipe.counters["bone_calibrations"] == 0 and pipe.body_for(PID) is first


def test_set_subject_keeps_calibrated_proportions(data):
    body, rec, cam, frames = data
    pipe = _pipe(cam)
    pipe.process(frames[0], cam.intrinsics)
    pp = pipe.persons[PID]
    pp.body = build_body(1.70, 70.0, PID, {"thigh": 1.05})   # as _adopt_proportions leaves it
    b = pipe.set_subject(PID, 1.80)
    assert b.params.height_m == 1.80 and b.params.proportion["thigh"] == 1.05
    assert pipe.persons[PID].body is b and not pipe.persons[PID].proportions_adopted


def test_keypoint_values_beyond_any_reading_are_refused(data):
    # NaN marks a missing landmark and is fine; +-inf and absurd magnitudes are no reading
    from dataclasses import replace
    from mocap_nodes.core.errors import InputValueError
    kp = data[3][0].persons[0]
    uv = kp.uv_px.copy()
    uv[3] = np.nan
    replace(kp, uv_px=uv).validate()
    for field, value in (("uv_px", 1e9), ("uv_px", -np.inf), ("xyz_rel_cam_m", np.inf), ("xyz_rel_cam_m", 1e6)):
        arr = getattr(kp, field).copy()
        arr[5] = value
        with pytest.raises(InputValueError, match=field):
            replace(kp, **{field: arr}).validate()


def test_a_frame_without_a_valid_fit_holds_with_that_reason(data):
    """Stage I finds no fit (every landmark below its confidence threshold): Stage III holds
    and says why ("no valid kinematic fit", counter hold_no_fit), not "nonfinite input"."""
    import copy
    _, _, cam, frames = data
    pipe = _pipe(cam)
    for fr in frames[:10]:
        pipe.process(fr, cam.intrinsics, _contacts_for(fr, valid=True))
    dim = copy.deepcopy(frames[10])
    dim.persons[0].confidence = np.full(33, 0.01)
    st = pipe.process(dim, cam.intrinsics, _contacts_for(dim, valid=True)).persons[0]
    assert not st.fit.valid
    assert st.physics.fallback == "hold" and st.physics.solver_status == "no valid kinematic fit"
    counters = pipe.persons[PID].physics.counters
    assert counters["hold_no_fit"] == 1 and counters["hold_nonfinite_input"] == 0
    assert np.all(np.isfinite(st.physics.q))  # the last physics state, held
    nxt = pipe.process(frames[11], cam.intrinsics, _contacts_for(frames[11], valid=True)).persons[0]
    assert nxt.physics.fallback is None and nxt.physics.solver_status == "ok"


def test_stamp_gate_rules():
    """core.types.StampGate: a single frame not after the last is held back; a second one
    restarts; the return after a frame stamped far ahead restarts at once; a duplicate of
    that far frame is only held back (it is no return to the old timeline)."""
    from mocap_nodes.core.types import StampGate
    S = 1_000_000_000
    g = StampGate(0.5)
    for t in (10 * S, 10 * S + S // 30):
        assert not g.holds_back(t)
        g.accept(t)
    assert g.holds_back(10 * S)                 # reordered: held back once
    assert not g.holds_back(10 * S) and not g.after_last(10 * S)  # again: restart
    g = StampGate(0.5)
    for t in (10 * S, 20 * S):                  # a frame stamped 10 s ahead
        g.accept(t)
    assert g.holds_back(20 * S)                 # its duplicate: held back, not a restart
    assert not g.holds_back(10 * S + S // 30)   # back on the old timeline: restart now
    g = StampGate(0.5)
    for t in (10 * S, 11 * S):                  # a real 1 s gap
        g.accept(t)
    assert g.holds_back(11 * S)                 # a duplicate after it is held back
    g = StampGate(0.5)
    for t in (10 * S, 11 * S):
        g.accept(t)
    # a frame from just after the one before the gap cannot be told from the return after a
    # far-ahead glitch: it restarts (not held back)
    assert not g.holds_back(10 * S + S // 30) and not g.after_last(10 * S + S // 30)


def _run_gate(g, arrived, processed=None, record_arrivals=False):
    """FrameJumpGate ``g`` over the frames ``arrived`` (stamps, in order), of which the
    caller processes ``processed`` (default all); ``record_arrivals``: every arrival goes to
    ``received()`` first (the nodes). Returns jumped_ahead of each processed frame."""
    out = []
    for t in arrived:
        if record_arrivals:
            g.received(t)
        if processed is None or t in processed:
            j = g.jumped_ahead(t)
            out.append(j)
            if not j:
                g.accept(t)
    return out


def test_frame_jump_gate_rules():
    """core.types.FrameJumpGate: in a dense stream a frame more than max_gap_s after the
    previous one is a jump ahead (once); back on the timeline goes on; one after the far
    frame confirms a time jump; a sparse stream (frames 1 s apart) has no jumps; a bag loop
    (back in time) is none either."""
    from mocap_nodes.core.types import FrameJumpGate
    S, F = 1_000_000_000, 33_333_333
    run = _run_gate

    t0 = 10 * S
    assert run(FrameJumpGate(0.5), [t0, t0 + F, t0 + 3600 * S, t0 + 2 * F, t0 + 3 * F]) == [False, False, True,
                                                                                       False, False]
    # a time jump: the far frame, then one after it (processed after the gap), then on
    assert run(FrameJumpGate(0.5), [t0, t0 + F, t0 + 10 * S, t0 + 10 * S + F, t0 + 10 * S + 2 * F]) == [
        False, False, True, False, False]
    # a sparse stream (1 fps camera, or a node processing every 30th frame): never a jump
    assert run(FrameJumpGate(0.5), [t0 + k * S for k in range(6)]) == [False] * 6
    # a bag loop back in time, then on: none; a dense stream again after it can jump
    g = FrameJumpGate(0.5)
    assert run(g, [t0, t0 + F, t0 + 2 * F, t0 - 5 * S, t0 - 5 * S + F, t0 - 5 * S + 2 * F]) == [False] * 6
    assert run(g, [t0 + 100 * S]) == [True]
    # the first frames decide nothing (no spacing known yet)
    assert run(FrameJumpGate(0.5), [t0, t0 + 3600 * S]) == [False, False]
    # a ~2 Hz stream whose intervals jitter around max_gap_s (a slow node): no jumps
    rng = np.random.default_rng(4)
    jitter = t0 + np.cumsum(rng.uniform(0.4, 0.6, 40) * S).astype(np.int64)
    assert not any(run(FrameJumpGate(0.5), [int(t) for t in jitter]))
    # a glitch right after one reordered frame is still one
    assert run(FrameJumpGate(0.5), [t0, t0 + F, t0 + 2 * F, t0 + F // 2, t0 + 3600 * S, t0 + 3 * F]) == [
        False, False, False, False, True, False]


def test_frame_jump_gate_judges_against_the_frame_that_arrived_before():
    """FrameJumpGate.received (what the nodes record as frames arrive): frames a busy node
    dropped from its queue are no jump (judged against the last processed frame, a 0.8 s
    worker stall made the next frame a "clock glitch"); the rules are the same when every
    frame is processed."""
    from mocap_nodes.core.types import FrameJumpGate
    S, F = 1_000_000_000, 33_333_333
    t0 = 10 * S

    def run(g, arrived, processed):
        return _run_gate(g, arrived, processed, record_arrivals=True)

    stream = [t0 + k * F for k in range(60)]                      # 2 s at 30 fps
    busy = stream[:5] + stream[-3:]                               # the worker stalled ~1.8 s
    assert run(FrameJumpGate(0.5), stream, busy) == [False] * 8
    g = FrameJumpGate(0.5)                                        # without received(): a jump
    assert [g.jumped_ahead(t) or g.accept(t) for t in busy][5] is True
    for seq, want in (([t0, t0 + F, t0 + 3600 * S, t0 + 2 * F, t0 + 3 * F], [False, False, True, False, False]),
                      ([t0, t0 + F, t0 + 10 * S, t0 + 10 * S + F, t0 + 10 * S + 2 * F],
                       [False, False, True, False, False])):
        assert run(FrameJumpGate(0.5), seq, seq) == want
    # a far frame that arrived after frames the worker dropped is still one
    seq = [t0 + k * F for k in range(10)] + [t0 + 3600 * S, t0 + 10 * F]
    assert run(FrameJumpGate(0.5), seq, seq[:3] + seq[-2:]) == [False, False, False, True, False]


def _feet_hidden(frame, intrinsics, how: str):
    """(frame, intrinsics) with the sole landmarks (heels, foot indices) out of view: the
    image cropped above them (``how`` = "outside": its height ends at the highest sole pixel;
    the landmarks stay confident) or the frame's copy with them at the confidence BlazePose
    gives guessed feet ("unsure")."""
    import copy
    import dataclasses
    from mocap_nodes.core.landmarks import SOLE_LANDMARKS
    idx = list(SOLE_LANDMARKS)
    if how == "outside":
        top = min(float(p.uv_px[idx, 1].min()) for p in frame.persons)
        return frame, dataclasses.replace(intrinsics, height=int(top))
    fr = copy.deepcopy(frame)
    for p in fr.persons:
        p.confidence[idx] = 0.3
    return fr, intrinsics


def test_a_foot_back_in_view_restarts_the_simulation(data):
    """After the passthrough for want of an observed foot, a foot back in view for
    unobserved_feet_passthrough_s (0.2 s: 6 frame intervals of 33.33 ms, just short of it,
    so the 8th frame back) re-initialises Stage III from the fit, and it simulates from there."""
    _, _, cam, frames = data
    pipe = _pipe(cam, contact_warmup_s=0.0)
    for fr in frames[:10]:
        fr, intr = _feet_hidden(fr, cam.intrinsics, "unsure")
        st = pipe.process(fr, intr, _contacts_for(fr, valid=True)).persons[0]
    assert st.physics.fallback == "passthrough" and st.physics.solver_status == "no foot observed"
    outs = [pipe.process(fr, cam.intrinsics, _contacts_for(fr, valid=True)).persons[0] for fr in frames[10:20]]
    assert all(o.physics.fallback == "passthrough" for o in outs[:7])    # frames 10-16: < 0.2 s back
    assert outs[7].physics.fallback == "reinit" and outs[7].physics.solver_status == "ok"
    assert all(o.physics.fallback is None and o.physics.solver_status == "ok" for o in outs[8:])
    np.testing.assert_array_equal(outs[-1].feet_observed, [True, True])


def test_unobserved_feet_passthrough_none_always_simulates(data):
    """``unobserved_feet_passthrough_s`` None: Stage III simulates on the guessed legs however
    long no foot is observed (the frames still say so)."""
    _, _, cam, frames = data
    pipe = _pipe(cam, unobserved_feet_passthrough_s=None, contact_warmup_s=0.0)
    for k, fr in enumerate(frames[:15]):
        fr, intr = _feet_hidden(fr, cam.intrinsics, "unsure")
        st = pipe.process(fr, intr, _contacts_for(fr, valid=True)).persons[0]
        assert st.physics.fallback == ("reinit" if k == 0 else None), (k, st.physics.solver_status)
    assert pipe.counters["no_foot_observed"] == 15 and pipe.counters["feet_unobserved_passthrough"] == 0
    with pytest.raises(ParameterError, match="unobserved_feet_passthrough_s"):
        _pipe(cam, unobserved_feet_passthrough_s=-1.0)


def test_an_arm_outside_the_image_is_reported(data):
    """PersonState.arms_observed: an arm whose wrist is outside the image (the image cropped
    beside it) or not confident is not observed; the other arm is."""
    import copy
    import dataclasses
    from mocap_nodes.core.landmarks import ARM_LANDMARKS, arms_observed
    _, _, cam, frames = data
    pipe = _pipe(cam)
    st = pipe.process(frames[0], cam.intrinsics).persons[0]
    np.testing.assert_array_equal(st.arms_observed, [True, True])
    kp = frames[1].persons[0]
    left_wrist_u = kp.uv_px[ARM_LANDMARKS[0][1], 0]
    right_wrist_u = kp.uv_px[ARM_LANDMARKS[1][1], 0]
    cut = dataclasses.replace(cam.intrinsics, width=int(max(left_wrist_u, right_wrist_u)) - 1)  # the image ends before one wrist
    st = pipe.process(frames[1], cut).persons[0]
    np.testing.assert_array_equal(st.arms_observed, [left_wrist_u < right_wrist_u, right_wrist_u < left_wrist_u])
    unsure = copy.deepcopy(frames[2])
    unsure.persons[0].confidence[list(ARM_LANDMARKS[1])] = 0.3
    np.testing.assert_array_equal(pipe.process(unsure, cam.intrinsics).persons[0].arms_observed, [True, False])
    np.testing.assert_array_equal(arms_observed(np.full(33, np.nan)), [False, False])


def test_sole_points_observed_by_confidence_and_image_bounds():
    from mocap_nodes.core.landmarks import SOLE_LANDMARKS, feet_observed, sides_observed_label, sole_points_observed
    conf = np.full(33, 0.9)
    uv = np.full((33, 2), 100.0)
    np.testing.assert_array_equal(sole_points_observed(conf, uv, (640, 480)), [True] * 4)
    conf[SOLE_LANDMARKS[0]], conf[SOLE_LANDMARKS[3]] = 0.49, np.nan
    uv[SOLE_LANDMARKS[2]] = [100.0, 480.0]                      # on the border: outside (v < height)
    np.testing.assert_array_equal(sole_points_observed(conf, uv, (640, 480)), [False, True, False, False])
    np.testing.assert_array_equal(sole_points_observed(conf), [False, True, True, False])  # no image bounds
    np.testing.assert_array_equal(sole_points_observed(conf, uv, (0, 0)), [False, True, True, False])
    uv[SOLE_LANDMARKS[1]] = np.nan
    np.testing.assert_array_equal(sole_points_observed(conf, uv, (640, 480)), [False] * 4)
    assert sides_observed_label(feet_observed([False, True, False, False])) == "left"
    assert sides_observed_label(feet_observed([False, False, True, False])) == "right"
    assert sides_observed_label(feet_observed([True, False, False, True])) == "both"
    assert sides_observed_label(feet_observed([False] * 4)) == "none" and sides_observed_label(None) == "unknown"


@pytest.mark.parametrize("how", ["outside", "unsure"])
def test_feet_out_of_view_are_reported_and_do_not_feed_the_floor(data, how):
    """An upper-body view (feet outside the image, or guessed at low confidence): each frame
    says so (``PersonState.feet_observed``, counted ``no_foot_observed``), Stage III pauses its
    balance rules that read the feet, and the automatic floor estimate takes no foot points
    from them while it takes them from the same frames with the feet in view."""
    _, _, cam, frames = data
    for hidden in (False, True):
        pipe = MocapPipeline(PipelineConfig(ground_mode="auto", auto_update_period_s=0.2))
        for fr in frames[:12]:
            fr, intr = _feet_hidden(fr, cam.intrinsics, how) if hidden else (fr, cam.intrinsics)
            st = pipe.process(fr, intr, _contacts_for(fr, valid=True)).persons[0]
        assert st.fit.valid
        if hidden:
            np.testing.assert_array_equal(st.feet_observed, [False, False])
            assert pipe.counters["no_foot_observed"] == 12
            assert pipe.persons[PID].physics.counters["feet_unobserved"] >= 1
            assert pipe.ground_estimator.n_points == 0
            # after unobserved_feet_passthrough_s (0.2 s) the fit is passed through, no forces
            stamps = np.array([fr.stamp_ns for fr in frames[:12]])
            late = int(np.sum((stamps - stamps[0]) * 1e-9 >= 0.2))  # frames 0.2 s or more after the first
            assert pipe.counters["feet_unobserved_passthrough"] == late >= 4
            assert st.physics.fallback == "passthrough" and st.physics.solver_status == "no foot observed"
            assert np.all(np.isnan(st.physics.foot_force_world_N))
            np.testing.assert_allclose(st.physics.q, st.fit.q)
        else:
            np.testing.assert_array_equal(st.feet_observed, [True, True])
            assert pipe.counters["no_foot_observed"] == 0
            assert pipe.persons[PID].physics.counters["feet_unobserved"] == 0
            assert pipe.ground_estimator.n_points > 0


def test_unobserved_feet_passthrough_has_hysteresis_and_spares_scene_supports(data):
    """The passthrough for want of an observed foot ends only once a foot has been observed
    for unobserved_feet_passthrough_s (a foot flickering into view for a frame does not
    restart Stage III), and frames with scene support contacts (a seat) are simulated: the
    seat carries the sitter whose feet are behind a table."""
    from mocap_nodes.core.landmarks import SOLE_LANDMARKS
    from mocap_nodes.core.pipeline import SceneInput
    body, _, cam, frames = data
    pipe = _pipe(cam, contact_warmup_s=0.0)
    trace = []
    for k, fr in enumerate(frames[:36]):
        fr, intr = _feet_hidden(fr, cam.intrinsics, "unsure")
        if k % 9 == 8:  # one heel confident in one frame of nine
            fr.persons[0].confidence[SOLE_LANDMARKS[0]] = 0.9
        trace.append(pipe.process(fr, intr, _contacts_for(fr, valid=True)).persons[0].physics.fallback)
    assert trace[0] == "reinit" and all(f == "passthrough" for f in trace[7:]), trace
    assert pipe.persons[PID].physics.counters["init"] == 1          # never restarted
    # a seat: a pelvis point on a support surface, every frame, feet hidden throughout
    pipe = _pipe(cam, contact_warmup_s=0.0)
    pelvis = body.pinocchio[0].frames[2].name
    for fr in frames[:15]:
        fr, intr = _feet_hidden(fr, cam.intrinsics, "unsure")
        q = pipe.persons[PID].fitter._q if PID in pipe.persons and pipe.persons[PID].fitter._q is not None \
            else body.neutral_q()
        seat = SceneInput(points_world_m=np.array([[q[0], q[1], q[2] - 0.1]]), body_normals_world=np.array([[0, 0, -1.0]]),
                          signed_distance_m=np.array([0.0]), link_frames=(pelvis,), probability=np.array([1.0]))
        st = pipe.process(fr, intr, _contacts_for(fr, valid=True), scene={PID: seat}).persons[0]
    assert pipe.counters["scene_contact_frames"] == 15 and pipe.counters["feet_unobserved_passthrough"] == 0
    assert st.physics.fallback is None and st.physics.solver_status == "ok"
    np.testing.assert_array_equal(st.feet_observed, [False, False])
