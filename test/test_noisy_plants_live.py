"""Settle / seek again over DDS (lockstep, recorded), and undeclared parameters per node."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import PAPER, record_lockstep

from esc_ros.analysis.replay import controller_config, replay
from esc_ros.analysis.verify import VerifyOptions, build_report
from esc_ros.launcher.processes import NodeProcess
from esc_ros.params import shipped_params_file
from esc_ros.recording.reader import read_run

RESEEK = shipped_params_file(1, "scheme2").with_name("example1_scheme2_reseek.yaml")


def test_a_moved_optimum_is_found_again_live_and_replays_exactly(tmp_path, ros_env):
    out = tmp_path / "reseek.mcap"
    _recorder, controller, _plant = record_lockstep(RESEEK, out, ros_env, tmp_path, 14000.0)
    run = read_run(out)
    report = build_report(run, VerifyOptions())
    new_star = PAPER[1]["theta_star"] + 0.3
    assert report["theta_star"] == pytest.approx(new_star, abs=1e-5)
    phases = [change["phase"] for change in report["phases"]["changes"]]
    assert phases == ["seeking", "settled", "seeking", "settled"]
    assert report["phases"]["reseeks"] == 1
    search = report["phases"]["searches"][0]
    assert 8000.0 <= search["t"] <= 8000.0 + 3 * 2 * 3.14159265 / 0.1
    assert search["recovery"]["1%"] is not None and search["t"] + search["recovery"]["1%"] < 14000
    assert report["final"]["error"] < 0.01
    assert "phase: settled -> seeking (drop)" in controller.output()
    differences = replay(run, controller_config(run, None)).differences
    assert max(d.largest for d in differences.values()) < 1e-9, differences
    assert differences["phase changes"].compared == 4  # the phase at start, then 3 changes
    verify = subprocess.run([sys.executable, "-m", "esc_ros.cli", "verify", str(out)],
                            capture_output=True, text=True, env=ros_env)
    assert "new searches: 1" in verify.stdout, verify.stdout + verify.stderr


NODE_TYPOS = [
    ("controller", ["--params-file", str(shipped_params_file(1, "scheme2")),
                    "-p", "gamm:=8.0"], "gamm", "gamma"),
    ("plant", ["-p", "noise_sdt:=0.1"], "noise_sdt", "noise_std"),
    ("recorder", ["-p", "output:=x.mcap", "-p", "chunksize:=4096"], "chunksize", "chunk_size"),
    ("player", ["-p", "input:=x.mcap", "-p", "rat:=2.0"], "rat", "rate"),
    ("relay", ["-p", "los:=0.1"], "los", "loss"),
]


@pytest.mark.parametrize(("node", "arguments", "typo", "meant"), NODE_TYPOS,
                         ids=[row[0] for row in NODE_TYPOS])
def test_a_misspelled_parameter_is_refused_with_the_closest_name(tmp_path, ros_env, node,
                                                                 arguments, typo, meant):
    process = NodeProcess(node, arguments, ros_env, tmp_path / f"{node}.log")
    assert process.wait(60.0) == 2, process.output()
    lines = [line for line in process.output().splitlines() if "error" in line]
    assert lines == [f"[{node}] error: parameter '{typo}' "
                     f"({'-p ' + next(a for a in arguments if a.startswith(typo))}) is not a "
                     f"parameter of the {node} node (did you mean '{meant}'?)"], \
        process.output()
    assert "Traceback" not in process.output()


def test_a_misspelled_parameter_in_a_params_file_section_is_refused(tmp_path, ros_env):
    params = tmp_path / "params.yaml"
    params.write_text(json.dumps({"/**/plant": {"ros__parameters": {"shift_att": 5.0}},
                                  "/**/controller": {"ros__parameters": {"scheme": "tan"}}}))
    process = NodeProcess("plant", ["--params-file", str(params)], ros_env,
                          tmp_path / "plant.log")
    assert process.wait(60.0) == 2, process.output()
    assert f"parameter 'shift_att' (--params-file {params}) is not a parameter of the plant " \
           "node (did you mean 'shift_at'?)" in process.output()


def test_phase_topic_diagnostics_and_the_seek_service(tmp_path, ros_env):
    from ros_probe import Probe
    from test_faults import FAST

    controller = NodeProcess("controller", [*FAST, "-p", "use_sim_time:=true",
                                            "-p", "settle_amplitude:=0.35"],
                             ros_env, tmp_path / "c.log")
    probe = Probe(ros_env)
    try:
        probe.wait_connected()
        assert probe.wait_for(lambda: probe.phases == ["seeking"], 10.0)  # latched at start
        j = lambda th: 1.0 + 4.0 * th - th * th  # noqa: E731  (max at 2)
        step = 0

        def lockstep(steps: int) -> None:
            nonlocal step
            for _ in range(steps):
                probe.publish_clock(step * 50_000_000)
                probe.publish_y(j(probe.thetas[-1] if probe.thetas else 0.0))
                step += 1
                assert probe.wait_for(lambda n=step: len(probe.thetas) == n, 10.0)

        while probe.phases[-1] != "settled":
            assert step < 4000, "never settled"
            lockstep(20)
        theta_hat = probe.theta_hats[-1]
        lockstep(20)
        assert probe.thetas[-20:] == [theta_hat] * 20  # held: theta = theta_hat, no dither
        assert probe.wait_for(lambda: probe.diagnostics and
                              probe.diagnostics[-1].get("phase") == "settled", 10.0)
        assert "settled_level" in probe.diagnostics[-1]
        response = probe.seek()
        assert response.success and "seeking from theta_hat" in response.message
        lockstep(40)
        assert probe.phases[-2:] == ["settled", "seeking"]
        assert probe.thetas[-40] == pytest.approx(theta_hat, abs=1e-12)  # phase 0: bumpless
        assert max(abs(t - theta_hat) for t in probe.thetas[-40:]) > 0.1  # dithering (a0 0.4)
    finally:
        probe.close()
        controller.stop()


def test_probe_tracking_live_replays_exactly_and_reports_its_steps(tmp_path, ros_env):
    """Example-1 with noise and a drift, probe tracking on, over DDS in lockstep (dt 0.5 s,
    the noise's density that of 0.05 at 0.25 s: the same run in fewer steps): the phase goes
    to tracking, replay recomputes every step, verify lists the windows and steps, and
    /diagnostics carries the tracking values."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from esc_ros.params import node_params

    scheme2 = shipped_params_file(1, "scheme2")
    params = tmp_path / "tracking.yaml"
    params.write_text(json.dumps({
        "/**/controller": {"ros__parameters": {
            **node_params(scheme2, "controller"), "settle_amplitude": 0.02,
            "reseek_drop": 0.05, "probe_interval": 1000.0, "probe_amplitude": 0.05,
            "reseek_amplitude": 0.2, "probe_tracking": True}},
        "/**/plant": {"ros__parameters": {
            **node_params(scheme2, "plant"), "dt": 0.5, "noise_std": 0.05 * 0.5 ** 0.5,
            "seed": 3,
            "drift_rate": 1e-5, "drift_start": 5000.0}}}))
    out = tmp_path / "tracking.mcap"
    record_lockstep(params, out, ros_env, tmp_path, 9000.0)
    run = read_run(out)
    report = build_report(run, VerifyOptions())
    assert "tracking" in [change["phase"] for change in report["phases"]["changes"]]
    tracking = report["phases"]["tracking"]
    assert tracking["windows"] >= 2 and tracking["steps"]
    differences = replay(run, controller_config(run, None)).differences
    assert max(d.largest for d in differences.values()) < 1e-9, differences
    last = None
    with open(out, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _schema, _channel, _message, decoded in reader.iter_decoded_messages(
                topics=["/diagnostics"]):
            values = {kv.key: kv.value for kv in decoded.status[0].values}
            if "tracking_steps" in values:
                last = values
    assert last is not None and int(last["tracking_steps"]) >= 1
    assert float(last["probe_pause"]) >= 0.0 and "drift_rate" in last
