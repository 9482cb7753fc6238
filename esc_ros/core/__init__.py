"""ROS-free core: the four ESC schemes, their filters and their configuration."""

from esc_ros.core.base import EscController, EscSignals, EscState, EscStatus, SampleRejected
from esc_ros.core.classical import Classical
from esc_ros.core.config import SCHEMES, ConfigError, EscConfig, KalmanConfig
from esc_ros.core.scheme1 import Scheme1
from esc_ros.core.scheme2 import Scheme2
from esc_ros.core.tan import Tan

_CONTROLLERS: dict[str, type[EscController]] = {
    cls.scheme: cls for cls in (Scheme1, Scheme2, Tan, Classical)
}


def make_controller(config: EscConfig) -> EscController:
    """The controller for ``config.scheme``."""
    return _CONTROLLERS[config.scheme](config)


__all__ = [
    "SCHEMES",
    "Classical",
    "ConfigError",
    "EscConfig",
    "EscController",
    "EscSignals",
    "EscState",
    "EscStatus",
    "KalmanConfig",
    "SampleRejected",
    "Scheme1",
    "Scheme2",
    "Tan",
    "make_controller",
]
