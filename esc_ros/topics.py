"""Topic names as recorded (absolute, for the default namespace) and the signals behind them."""

from __future__ import annotations

Y = "/y"
THETA = "/theta"
CLOCK = "/clock"
PLANT_U = "/plant/u"
DIAGNOSTICS = "/diagnostics"
PHASE = "/controller/phase"  # std_msgs/String: seeking, settled or probing, when it changes

# controller ~/<signal> topics: private topic name -> EscSignals field
CONTROLLER_SIGNALS = {
    "theta_hat": "theta_hat",
    "amplitude": "amplitude",
    "xi": "xi",
    "eta": "eta",
    "gradient_estimate": "gradient_estimate",
}


def controller_topic(signal: str, node: str = "/controller") -> str:
    return f"{node}/{signal}"


def controller_signal_topics(scheme: str) -> dict[str, str]:
    """{recorded topic: EscSignals field} for a scheme (only scheme-1 has a gradient estimate)."""
    return {
        controller_topic(name): field
        for name, field in CONTROLLER_SIGNALS.items()
        if name != "gradient_estimate" or scheme == "scheme1"
    }
