"""Test-side ROS participants, each in a private rclpy Context (as rclpy's own tests do).

``Probe`` publishes y and /clock, watches theta and /diagnostics, and calls a node's services
and parameter service, so fault tests can drive a controller process from outside.
"""

from __future__ import annotations

import os
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from esc_ros.nodes.common import DATA_QOS, EVENT_QOS, LATCHED_QOS, clock_message


def parameter_value(value) -> ParameterValue:
    if isinstance(value, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    if isinstance(value, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    if isinstance(value, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=str(value))


class Participant:
    """One rclpy node in a context of its own, on the test's domain, spun by the test."""

    def __init__(self, env: dict[str, str], name: str) -> None:
        self._saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID",
                                                      "ROS_AUTOMATIC_DISCOVERY_RANGE")}
        os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def wait_for(self, predicate, timeout: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return False

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        for key, value in self._saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


class Probe(Participant):
    """Plays the plant for a controller: publishes y and /clock, watches theta, theta_hat,
    the phase and /diagnostics, and calls the controller's services."""

    def __init__(self, env: dict[str, str], controller: str = "/controller") -> None:
        super().__init__(env, "fault_probe")
        self.thetas: list[float] = []
        self.theta_hats: list[float] = []
        self.diagnostics: list[dict] = []
        self.y = self.node.create_publisher(Float64, "/y", DATA_QOS)
        self.clock = self.node.create_publisher(Clock, "/clock", DATA_QOS)
        self.node.create_subscription(Float64, "/theta", lambda m: self.thetas.append(m.data),
                                      DATA_QOS)
        # theta_hat from the controller's ~/state, found by its layout's names
        self.node.create_subscription(Float64MultiArray, f"{controller}/state",
                                      self._on_state, DATA_QOS)
        self.state_layouts: list[str] = []
        self.node.create_subscription(String, f"{controller}/state_layout",
                                      lambda m: self.state_layouts.append(m.data), LATCHED_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self.phases: list[str] = []
        self.node.create_subscription(String, f"{controller}/phase",
                                      lambda m: self.phases.append(m.data), EVENT_QOS)
        self._controller = controller

    def _on_state(self, message: Float64MultiArray) -> None:
        entries = message.layout.dim[0].label.split(",")
        self.theta_hats.append(message.data[entries.index("theta_hat")])

    def _on_diagnostics(self, message: DiagnosticArray) -> None:
        for status in message.status:
            entry = {value.key: value.value for value in status.values}
            entry["level"], entry["message"] = int.from_bytes(status.level, "little") \
                if isinstance(status.level, bytes) else int(status.level), status.message
            self.diagnostics.append(entry)

    def wait_connected(self, timeout: float = 30.0) -> None:
        assert self.wait_for(lambda: self.y.get_subscription_count() > 0, timeout)
        self.spin(0.5)

    def publish_y(self, value: float) -> None:
        self.y.publish(Float64(data=value))

    def publish_clock(self, t_ns: int) -> None:
        self.clock.publish(clock_message(t_ns))

    def _call(self, service_type, name: str, request):
        client = self.node.create_client(service_type, name)
        assert client.wait_for_service(timeout_sec=20.0), f"no service {name}"
        future = client.call_async(request)
        self.executor.spin_until_future_complete(future, timeout_sec=20.0)
        self.node.destroy_client(client)
        assert future.done(), f"{name} did not answer"
        return future.result()

    def set_parameter(self, name: str, value):
        request = SetParameters.Request(parameters=[Parameter(name=name,
                                                              value=parameter_value(value))])
        return self._call(SetParameters, f"{self._controller}/set_parameters",
                          request).results[0]

    def get_parameter(self, name: str):
        response = self._call(GetParameters, f"{self._controller}/get_parameters",
                              GetParameters.Request(names=[name]))
        value = response.values[0]
        return {ParameterType.PARAMETER_DOUBLE: value.double_value,
                ParameterType.PARAMETER_STRING: value.string_value,
                ParameterType.PARAMETER_INTEGER: value.integer_value,
                ParameterType.PARAMETER_BOOL: value.bool_value}.get(value.type)

    def enable(self, on: bool):
        return self._call(SetBool, f"{self._controller}/enable", SetBool.Request(data=on))

    def reset(self):
        return self._call(Trigger, f"{self._controller}/reset", Trigger.Request())

    def seek(self):
        return self._call(Trigger, f"{self._controller}/seek", Trigger.Request())

    def change_state(self, label: str) -> bool:
        """Request a lifecycle transition of a managed controller; True if it succeeded."""
        return self._call(ChangeState, f"{self._controller}/change_state",
                          ChangeState.Request(transition=Transition(label=label))).success

    def lifecycle_state(self) -> str:
        return self._call(GetState, f"{self._controller}/get_state",
                          GetState.Request()).current_state.label
