"""The core's parameter checks: a wrong type or value is a ParameterError naming the field,
never a bare TypeError / ValueError, never silently truncated (a bool is no number, 2.7 no
integer)."""
import numpy as np
import pytest

from mocap_nodes.core.balance import FloorPlane, LeanPrior
from mocap_nodes.core.body_model import BodyParams
from mocap_nodes.core.kinematic_fit import FitParams
from mocap_nodes.core.physics import PhysicsParams
from mocap_nodes.core.pipeline import PipelineConfig
from mocap_nodes.core.contacts import ContactRule
from mocap_nodes.core.errors import ParameterError, check_int, check_number
from mocap_nodes.core.keypoints.blazepose import check_common_parameters
from mocap_nodes.core.mass import MassParams
from mocap_nodes.core.scene import ContactParams
from mocap_nodes.core.scene_fit import LocalizationParams, ResolveParams, TrackerParams

BAD = [
    ("scale_bounds low", lambda: LocalizationParams(scale_bounds=("a", 2)).validated()),
    ("lambda_smooth", lambda: LocalizationParams(lambda_smooth="x").validated()),
    ("rounds", lambda: LocalizationParams(rounds=True).validated()),
    ("elites", lambda: ResolveParams(elites=True).validated()),
    ("pin_creep_rate_hz", lambda: TrackerParams(pin_creep_rate_hz=None).validated()),
    ("non_support_margin_m", lambda: ContactParams(non_support_margin_m="x").validated()),
    ("reference_frames", lambda: ContactRule(reference_frames="x").validate()),
    ("reference_frames", lambda: ContactRule(reference_frames=2.7).validate()),
    ("max_people", lambda: check_common_parameters("x", 0.5, 1)),
    ("max_people", lambda: check_common_parameters(2.9, 0.5, 1)),
    ("min_detection_score", lambda: check_common_parameters(1, 1.0, 1)),
    ("MassParams.grid_step_kg", lambda: MassParams(grid_step_kg=True).validated()),
    ("MassParams.min_grf_frames", lambda: MassParams(min_grf_frames=2.5).validated()),
    ("MassParams.use_grf", lambda: MassParams(use_grf=1).validated()),
    ("offset_m", lambda: FloorPlane(offset_m="x")),
    # these used float() or math.isfinite: "2" and True passed, "a" was a bare TypeError
    ("w_ik", lambda: FitParams(w_ik="2").validated()),
    ("w_ik", lambda: FitParams(w_ik=True).validated()),
    ("iterations", lambda: FitParams(iterations=2.0).validated()),
    ("forget_after_s", lambda: PipelineConfig(forget_after_s="5").validated()),
    ("camera_height_m", lambda: PipelineConfig(camera_height_m=True).validated()),
    ("tau_s", lambda: LeanPrior(tau_s="a")),
    ("target_velocity_cutoff_hz", lambda: PhysicsParams(target_velocity_cutoff_hz=-1.0).validated()),
    ("target_velocity_cutoff_hz", lambda: PhysicsParams(target_velocity_cutoff_hz=0.0).validated()),
    ("proportions", lambda: BodyParams(1.7, 70.0, "p", {"thigh": "1.1"}).validated()),
]


@pytest.mark.parametrize("name, make", BAD, ids=[f"{n}-{k}" for k, (n, _) in enumerate(BAD)])
def test_bad_parameter_is_a_parameter_error_naming_it(name, make):
    with pytest.raises(ParameterError, match=name):
        make()


def test_the_defaults_pass():
    for p in (LocalizationParams(), ResolveParams(), TrackerParams(), ContactParams(), MassParams()):
        assert p.validated() is p
    ContactRule().validate()
    check_common_parameters(np.int64(2), 0.5, 1)   # numpy integers are integers


def test_check_number_and_check_int_bounds():
    assert check_number("x", 0, 0.0) == 0.0 and check_number("x", np.float32(0.5), 0.0, 1.0, high_open=True) == 0.5
    for v, kw in ((0.0, dict(low=0.0, low_open=True)), (1.0, dict(high=1.0, high_open=True)), (-1e-9, dict(low=0.0)),
                  (float("nan"), {}), (float("inf"), {}), (True, {}), ("1", {}), (None, {})):
        with pytest.raises(ParameterError, match="x: expected"):
            check_number("x", v, **kw)
    assert check_int("n", np.int32(3), 1, 3) == 3
    for v in (0, 4, 2.0, True, "2"):
        with pytest.raises(ParameterError, match="n: expected an integer"):
            check_int("n", v, 1, 3)
