"""The controller's operating policy (core/runtime.py), offline: what a sample, a quiet input,
a service call, an activation and a parameter change do, with the node's outlet replaced by a
recorder of what would have been published. Times are given, not read from a clock."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from esc_ros.core import ConfigError, EscConfig, make_controller
from esc_ros.core.checkpoint import CheckpointError
from esc_ros.core.runtime import (
    DISABLED,
    DIVERGED,
    HOLD,
    INACTIVE,
    KEEPING_THETA_HAT,
    RESENT,
    RESET,
    RUNAWAY_AMPLITUDES,
    SEEK,
    SETTINGS,
    STALLED,
    ControllerRuntime,
    check_settings,
)
from esc_ros.params import node_params

MS = 1_000_000  # ns
THETA_HAT0 = 0.3
A0 = 0.2


class Outlet:
    """What the node would publish and log, in order."""

    def __init__(self) -> None:
        self.answers: list[tuple[float, tuple[float, float] | None, str | None]] = []
        self.events: list[tuple[str, str]] = []
        self.infos: list[str] = []
        self.warnings: list[str] = []
        self.waiting_for_clock = False
        self.signals = []
        self.calls = 0  # every call the runtime makes of its outlet

    def answer(self, theta, sample, phase, signals) -> None:
        self.answers.append((theta, sample, phase))
        self.signals.append(signals)
        self.calls += 1

    def event(self, kind: str, detail: str = "") -> None:
        self.events.append((kind, detail))

    def info(self, text: str) -> None:
        self.infos.append(text)

    def warning(self, text: str) -> None:
        self.warnings.append(text)

    def wait_for_clock(self, wait: bool) -> None:
        self.waiting_for_clock = wait
        self.calls += 1

    def clock_went_back(self, from_ns: int, to_ns: int) -> None:
        self.warnings.append(f"clock went back from {from_ns} to {to_ns}")
        self.calls += 1


def _config(**overrides) -> EscConfig:
    return EscConfig(**{"scheme": "scheme2", "omega": 10.0, "k": 1.0, "omega_h": 1.0,
                        "omega_l": 0.5, "decay_rate": 0.5, "a0": A0, "theta_hat0": THETA_HAT0,
                        **overrides})


def _runtime(active: bool = True, config: EscConfig | None = None, **settings):
    config = config or _config()
    outlet = Outlet()
    table = check_settings({name: p.default for name, p in SETTINGS.items()} | settings)
    runtime = ControllerRuntime(make_controller(config), config.to_params(), table, outlet,
                                wall=0.0, active=active)
    return runtime, outlet


def _feed(runtime, count: int, start_ms: int = 10, wall: float = 0.0, y: float = 1.0):
    """``count`` samples 10 ms apart from ``start_ms``, all at wall time ``wall``."""
    for k in range(count):
        runtime.receive((start_ms + 10 * k) * MS, y, wall)


def test_every_valid_sample_is_one_step_answered_with_its_time_and_value():
    runtime, outlet = _runtime()
    _feed(runtime, 3)
    assert runtime.controller.status.samples == 3
    assert [sample for _, sample, _ in outlet.answers] == [(0.01, 1.0), (0.02, 1.0), (0.03, 1.0)]
    assert outlet.answers[-1][0] == runtime.controller.status.theta
    assert runtime.samples_received == 3 and runtime.samples_rejected == 0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_sample_is_counted_and_changes_nothing(bad):
    runtime, outlet = _runtime()
    _feed(runtime, 2)
    state = runtime.controller.get_state()
    runtime.receive(50 * MS, bad, 0.0)
    assert runtime.controller.get_state() == state and len(outlet.answers) == 2
    assert (runtime.samples_received, runtime.samples_rejected) == (3, 1)
    assert "not finite" in outlet.warnings[-1]


def test_a_flood_of_bad_samples_is_one_warning_per_period():
    runtime, outlet = _runtime()
    for k in range(100):
        runtime.receive(k * MS, math.nan, wall=k * 0.01)  # 1 s of them
    runtime.receive(200 * MS, math.nan, wall=5.5)
    assert runtime.samples_rejected == 101
    assert len(outlet.warnings) == 2 and "(101 so far)" in outlet.warnings[1]


def test_no_valid_sample_for_the_input_timeout_holds_theta_at_theta_hat_once():
    runtime, outlet = _runtime(input_timeout=2.0)
    runtime.watch_input(100.0)
    assert not outlet.events, "nothing to hold before the first sample"
    _feed(runtime, 5, wall=10.0)
    runtime.watch_input(11.9)
    assert not runtime.stalled
    runtime.receive(200 * MS, math.nan, 11.95)  # an invalid sample does not keep it alive
    runtime.watch_input(12.1)
    assert runtime.stalled and outlet.events == [(HOLD, STALLED)]
    theta, sample, _ = outlet.answers[-1]
    assert sample is None and theta == runtime.controller.status.theta_hat
    assert not runtime.diagnostics(12.1).ok
    assert "stale input" in runtime.diagnostics(12.1).message
    runtime.watch_input(20.0)
    assert outlet.events == [(HOLD, STALLED)], "held once, not at every check"


def test_the_next_sample_after_a_stall_resumes_from_theta_hat():
    runtime, outlet = _runtime(input_timeout=2.0)
    _feed(runtime, 5, wall=10.0)
    runtime.watch_input(13.0)
    theta_hat = runtime.controller.status.theta_hat
    runtime.receive(500 * MS, 1.0, 14.0)
    assert not runtime.stalled and "resuming" in outlet.infos[-1]
    assert runtime.controller.status.samples == 6
    assert outlet.answers[-1][0] == pytest.approx(theta_hat, abs=1e-12), \
        "bumpless: the dither restarts at angle 0"
    assert runtime.diagnostics(14.0).ok


def test_disabled_holds_counts_samples_without_stepping_and_does_not_time_out():
    runtime, outlet = _runtime(input_timeout=1.0)
    _feed(runtime, 3)
    text = runtime.enable(False)
    assert outlet.events == [(HOLD, DISABLED)] and "disabled; theta held at" in text
    assert outlet.answers[-1][0] == runtime.controller.status.theta_hat
    _feed(runtime, 4, start_ms=100)
    assert runtime.samples_received == 7 and runtime.controller.status.samples == 3
    runtime.watch_input(50.0)
    assert outlet.events == [(HOLD, DISABLED)] and not runtime.stalled
    assert runtime.diagnostics(50.0).message == "disabled: theta held at theta_hat"
    assert runtime.enable(False) == "disabled" and len(outlet.events) == 1
    assert runtime.enable(True) == "enabled; resuming from theta_hat"
    _feed(runtime, 1, start_ms=200)
    assert runtime.controller.status.samples == 4


def test_an_inactive_controller_answers_the_newest_waiting_sample_at_activation():
    runtime, outlet = _runtime(active=False, input_timeout=1.0)
    runtime.receive(10 * MS, 1.0, 0.0)
    runtime.receive(20 * MS, 2.0, 0.5)
    assert not outlet.answers and runtime.samples_received == 2
    runtime.watch_input(100.0)
    assert not outlet.events
    assert runtime.diagnostics(0.0).message.startswith("inactive")
    runtime.activate(wall=100.0)
    assert [sample for _, sample, _ in outlet.answers] == [(0.02, 2.0)]
    runtime.watch_input(100.9)
    assert not runtime.stalled, "the timeout counts from the activation"
    runtime.deactivate()
    assert outlet.events == [(HOLD, INACTIVE)] and not runtime.active
    _feed(runtime, 1, start_ms=30)
    assert len(outlet.answers) == 2, "only the hold's answer after the deactivation"


def test_after_a_reactivation_the_input_timeout_counts_from_it():
    runtime, outlet = _runtime(input_timeout=1.0)
    _feed(runtime, 3, wall=10.0)
    runtime.deactivate()
    runtime.activate(wall=100.0)  # no sample came while inactive
    runtime.watch_input(100.5)
    assert not runtime.stalled and outlet.events == [(HOLD, INACTIVE)]
    runtime.watch_input(101.5)
    assert runtime.stalled


def test_deactivating_before_any_sample_sends_nothing():
    runtime, outlet = _runtime()
    runtime.deactivate()
    assert not outlet.answers and not outlet.events


def test_a_sample_before_its_clock_moved_waits_and_the_newest_is_taken_when_it_moves():
    runtime, outlet = _runtime()
    _feed(runtime, 1)
    runtime.receive(10 * MS, 2.0, 0.0)  # the /clock tick of this step is still in flight
    assert outlet.waiting_for_clock and len(outlet.answers) == 1
    runtime.receive(10 * MS, 3.0, 0.0)
    assert runtime.samples_rejected == 1 and "replaced" in outlet.warnings[-1]
    runtime.clock_advanced(20 * MS, 0.0)
    assert outlet.answers[-1][1] == (0.02, 3.0)
    runtime.receive(30 * MS, 1.0, 0.0)
    assert not outlet.waiting_for_clock


def test_a_sample_in_order_is_one_answer_carrying_the_steps_signals_and_nothing_else():
    """One trip per sample: the node hands y over once and gets back one answer with the
    step's theta, sample, phase and signals; no clock callback is asked for or cancelled."""
    runtime, outlet = _runtime()
    _feed(runtime, 50)
    assert outlet.calls == 50 and len(outlet.signals) == 50
    signals = outlet.signals[-1]
    assert (signals.theta, signals.theta_hat) == (runtime.controller.status.theta,
                                                  runtime.controller.status.theta_hat)
    assert outlet.answers[-1][0] == signals.theta


def test_a_sample_older_than_the_last_says_the_clock_went_back():
    runtime, outlet = _runtime()
    _feed(runtime, 3)
    runtime.receive(5 * MS, 1.0, 0.0)
    assert outlet.warnings[-1] == f"clock went back from {30 * MS} to {5 * MS}"
    assert len(outlet.answers) == 3


def test_a_restored_controller_answers_the_resent_step_without_integrating_it(tmp_path):
    path = tmp_path / "state.json"
    first, _ = _runtime()
    _feed(first, 20)
    assert first.save(path)
    runtime, outlet = _runtime()
    assert runtime.restore(path)
    restored = runtime.controller.get_state()
    runtime.receive(200 * MS, 1.0, 0.0)  # the last step the checkpoint holds, sent again
    assert outlet.events == [(RESENT, "")]
    # restored as after a hold: theta = theta_hat, the dither restarting from there
    assert outlet.answers == [(first.controller.status.theta_hat, None, None)]
    assert runtime.controller.get_state() == restored
    runtime.receive(210 * MS, 1.0, 0.0)
    assert runtime.controller.status.samples == 21


def test_a_bad_state_file_stops_the_start_unless_told_to_start_fresh(tmp_path):
    path = tmp_path / "state.json"
    path.write_text("{not json")
    runtime, _ = _runtime()
    with pytest.raises(CheckpointError, match="start_fresh_on_bad_state:=true"):
        runtime.restore(path)
    runtime, outlet = _runtime(start_fresh_on_bad_state=True)
    assert not runtime.restore(path) and "starting from the initial state" in outlet.warnings[0]
    assert not runtime.save(path), "nothing is saved before the first sample"


def test_converged_is_every_axis_amplitude_at_or_below_the_threshold():
    runtime, _ = _runtime(converged_amplitude=A0)
    _feed(runtime, 1)
    assert runtime.diagnostics(0.0).message == "converged"
    assert runtime.diagnostics(0.0).values["converged"] == "true"
    runtime, _ = _runtime(converged_amplitude=A0 / 2)
    _feed(runtime, 1)
    assert runtime.diagnostics(0.0).message == "seeking"
    runtime, _ = _runtime(converged_amplitude=A0)
    assert runtime.diagnostics(0.0).message == "waiting for the first y"
    axes = _config(omega=[10.0, 13.0], a0=[A0, A0 / 2], theta_hat0=[0.0, 0.0])
    runtime, _ = _runtime(config=axes, converged_amplitude=A0 / 2)
    _feed(runtime, 1)
    assert runtime.diagnostics(0.0).message == "seeking", "one axis above the threshold"


def test_the_samples_answered_with_a_clamped_theta_are_counted():
    theta_max = THETA_HAT0 + A0 / 2  # the dither's upper third is cut off
    runtime, outlet = _runtime(config=_config(theta_max=theta_max))
    _feed(runtime, 200)
    at_the_limit = sum(1 for theta, _, _ in outlet.answers if theta == theta_max)
    assert 0 < at_the_limit < 200
    assert runtime.diagnostics(0.0).values["clamped_samples"] == str(at_the_limit)


def test_reset_and_seek_are_events_and_reset_may_keep_theta_hat():
    runtime, outlet = _runtime(reset_keeps_theta_hat=True)
    _feed(runtime, 50, y=5.0)
    theta_hat = runtime.controller.status.theta_hat
    assert theta_hat != THETA_HAT0
    runtime.reset()
    assert outlet.events[-1] == (RESET, KEEPING_THETA_HAT)
    assert runtime.controller.status.theta_hat == theta_hat
    runtime, outlet = _runtime()
    _feed(runtime, 50, y=5.0)
    assert runtime.reset() == f"reset; theta_hat = {THETA_HAT0:g}"
    assert outlet.events[-1] == (RESET, "")
    assert runtime.seek().startswith("seeking from theta_hat")
    assert outlet.events[-1] == (SEEK, "")


def test_a_phase_change_goes_with_the_step_that_made_it_and_is_said_once():
    config = _config(settle_amplitude=0.15, decay_rate=5.0)
    runtime, outlet = _runtime(config=config)
    assert runtime.new_phase() is None
    _feed(runtime, 200)
    phases = [phase for _, _, phase in outlet.answers if phase is not None]
    assert phases == ["settled"]
    assert any(text.startswith("phase: seeking -> settled") for text in outlet.infos)


def test_a_live_change_is_checked_whole_and_applied_only_when_told():
    runtime, _ = _runtime()
    with pytest.raises(ConfigError, match="'k'"):
        runtime.check_change({"k": -1.0})
    with pytest.raises(ValueError, match="'scheme' cannot change while running"):
        runtime.check_change({"scheme": "tan"})
    with pytest.raises(ValueError, match="'state_file' cannot change while configured"):
        runtime.check_change({"state_file": "/tmp/elsewhere.json"})
    with pytest.raises(ValueError, match="input_timeout"):
        runtime.check_change({"input_timeout": 0.0})
    change = runtime.check_change({"k": 2.0, "input_timeout": 9.0})
    assert runtime.config.k == 1.0 and runtime.settings["input_timeout"] == 5.0
    runtime.apply(change)
    assert runtime.config.k == 2.0 and runtime.controller.config.k == 2.0
    assert runtime.settings["input_timeout"] == 9.0


# the realtime test plant's controller, sampled at 50 Hz (it settles and watches for drops)
LOOP = EscConfig.from_params(node_params(Path(__file__).parent / "data" / "realtime_reseek.yaml",
                                         "controller"))


def _closed_loop(runtime, outlet, rise: float, samples: int, first: int = 1) -> None:
    """The runtime with y = rise + 5 - (theta - 2)^2 (the realtime test plant's map raised by
    ``rise``) closed over the thetas it answers, 20 ms apart from sample ``first``."""
    theta = LOOP.theta_hat0
    for k in range(first, first + samples):
        runtime.receive(k * 20 * MS, rise + 5.0 - (theta - 2.0) * (theta - 2.0), k * 0.02)
        theta = outlet.answers[-1][0] if outlet.answers else theta


def test_a_loop_that_runs_away_sends_nothing_more_until_reset(tmp_path):
    """eta0 = 0 under a y of about 101: the high-pass's start transient throws theta_hat far
    off, where the map's slope makes the loop unstable: without the rule theta reaches 1e22
    in 2 s and overflows later."""
    runtime, outlet = _runtime(config=LOOP, reset_keeps_theta_hat=True)
    _closed_loop(runtime, outlet, rise=96.0, samples=500)
    sent = [theta for theta, _, _ in outlet.answers]
    assert all(abs(theta - LOOP.theta_hat0) <= RUNAWAY_AMPLITUDES * LOOP.a0 for theta in sent)
    assert runtime.diverged and [kind for kind, _ in outlet.events] == [DIVERGED]
    assert outlet.warnings[0].startswith("diverged: theta = ")
    assert f"at sample {len(sent) + 1}, not sent" in outlet.warnings[0]
    assert "~/reset" in outlet.warnings[0]
    taken = len(sent) + 1  # the one that diverged was stepped, not sent
    assert runtime.controller.status.samples == taken
    assert runtime.samples_rejected == 500 - taken
    diagnostics = runtime.diagnostics(10.0)
    assert not diagnostics.ok and diagnostics.message.startswith("diverged")
    assert not runtime.save(tmp_path / "state.json"), "the last good checkpoint stays"
    runtime.watch_input(100.0)
    runtime.enable(False)
    assert len(outlet.answers) == len(sent) and outlet.events[-1][0] == DIVERGED, "no hold"
    assert not runtime.stalled and not any("no valid y" in text for text in outlet.warnings)
    runtime.enable(True)
    assert runtime.seek() == "diverged: ~/reset first"
    runtime.reset()
    assert outlet.events[-1] == (RESET, ""), "a diverged theta_hat is not kept"
    assert runtime.controller.status.theta_hat == LOOP.theta_hat0
    _closed_loop(runtime, outlet, rise=0.0, samples=1, first=501)
    assert len(outlet.answers) == len(sent) + 1 and runtime.diagnostics(10.0).ok


def test_the_same_loop_under_its_own_map_converges_without_a_warning():
    runtime, outlet = _runtime(config=LOOP)
    _closed_loop(runtime, outlet, rise=0.0, samples=3000)
    assert not runtime.diverged and not outlet.warnings
    assert outlet.answers[-1][0] == pytest.approx(2.0, abs=0.2)


def test_the_reach_follows_a_live_change_of_the_start():
    """An operator moves the start far off (theta_hat0 live, then ~/reset): the controller
    starts there, it has not run away."""
    runtime, outlet = _runtime()
    _feed(runtime, 5)
    far = THETA_HAT0 + 10 * RUNAWAY_AMPLITUDES * A0
    runtime.apply(runtime.check_change({"theta_hat0": far}))
    runtime.reset()
    _feed(runtime, 5, start_ms=100)
    assert not runtime.diverged and outlet.answers[-1][0] == pytest.approx(far, abs=1.0)


@pytest.mark.filterwarnings("ignore:overflow")  # numpy's, on the way to the absurd theta
@pytest.mark.parametrize("glitch", [1e308, -1e308])
def test_a_theta_that_is_not_finite_or_wild_is_never_sent(glitch):
    """A wild sample (a sensor's overflow value) makes the next theta absurd."""
    runtime, outlet = _runtime(config=_config(omega=[10.0, 13.0], a0=[A0, A0],
                                              theta_hat0=[0.0, 0.0]))
    _feed(runtime, 20)
    runtime.receive(300 * MS, glitch, 0.0)
    _feed(runtime, 5, start_ms=310)
    assert len(outlet.answers) == 20 and runtime.diverged
    assert runtime.samples_rejected == 5
