"""Properties of the core for any input, found by hypothesis rather than picked by hand."""

from __future__ import annotations

import json
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from esc_ros.core import EscConfig, SampleRejected, make_controller
from esc_ros.core.checkpoint import load_checkpoint, save_checkpoint

SCHEMES = ("scheme1", "scheme2", "tan", "classical")
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
intervals = st.floats(min_value=1e-4, max_value=50.0)
samples = st.lists(st.tuples(intervals, finite), min_size=1, max_size=60)


def _controller(scheme: str, theta_min: float = -math.inf, theta_max: float = math.inf,
                **extra):
    params = {"scheme": scheme, "omega": 0.7, "k": 0.05, "a0": 0.5, "theta_hat0": 0.0,
              "theta_min": theta_min, "theta_max": theta_max, **extra}
    if scheme != "tan":
        params.update(omega_h=0.3, omega_l=0.2)
    if scheme != "classical":
        params.update(decay_rate=0.01, gamma=2.0)
    return make_controller(EscConfig.from_params(params))


@settings(max_examples=60, deadline=None)
@given(scheme=st.sampled_from(SCHEMES), data=samples,
       bounds=st.tuples(st.floats(-5.0, 0.0), st.floats(0.1, 5.0)),
       settle=st.sampled_from([0.0, 0.2]))
def test_any_finite_samples_keep_the_state_finite_and_theta_within_its_limits(
        scheme, data, bounds, settle):
    extra = {"settle_amplitude": settle, "reseek_drop": 1.0} if settle and \
        scheme != "classical" else {}
    controller = _controller(scheme, *bounds, **extra)
    t = 0.0
    for taken, (dt, y) in enumerate(data, 1):
        t += dt
        theta = controller.step(t, y)
        assert bounds[0] <= theta <= bounds[1]
        # the status counts every sample taken, seeking or held (nodes and replay ask it
        # whether any was)
        assert controller.status.samples == taken and controller.status.t_last == t
        state = controller.state
        for value in (state.theta_hat, state.amplitude, state.eta, state.xi, state.theta):
            assert math.isfinite(value)
        assert state.amplitude >= 0.0


@settings(max_examples=60, deadline=None)
@given(scheme=st.sampled_from(SCHEMES), data=samples,
       bad=st.sampled_from([math.nan, math.inf, -math.inf]), back=st.floats(0.0, 10.0))
def test_rejected_samples_never_change_the_state(scheme, data, bad, back):
    controller = _controller(scheme)
    t = 0.0
    for dt, y in data:
        t += dt
        controller.step(t, y)
    before = json.dumps(controller.get_state())
    for sample in ((t + 1.0, bad), (bad, 1.0), (t - back, 1.0)):  # not finite; time going back
        try:
            controller.step(*sample)
        except SampleRejected:
            pass
        else:
            raise AssertionError(f"sample {sample} was taken")
        assert json.dumps(controller.get_state()) == before


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scheme=st.sampled_from(SCHEMES), data=samples, settle=st.booleans())
def test_a_checkpoint_round_trip_is_exact(tmp_path, scheme, data, settle):
    extra = {"settle_amplitude": 0.45, "reseek_drop": 0.5} if settle and \
        scheme != "classical" else {}
    controller = _controller(scheme, **extra)
    t = 0.0
    for dt, y in data:
        t += dt
        controller.step(t, y)
    path = tmp_path / "state.json"
    save_checkpoint(path, controller)
    restored = _controller(scheme, **extra)
    load_checkpoint(path, restored)
    controller.hold()  # what a restore does
    assert json.dumps(restored.get_state()) == json.dumps(controller.get_state())
