"""Controller checkpoints: the whole state in one JSON file, written atomically.

A checkpoint holds every filter state, scheme-1's Kalman mean and covariance, the amplitude,
the time origin, and the configuration it was made with. A restored controller resumes like
after a hold (the dither restarts at angle 0), so theta continues from theta_hat without a
new transient from theta_hat(0).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from esc_common.errors import EscRosError
from esc_ros.core.base import EscController
from esc_ros.core.config import FIXED_WHILE_RUNNING
from esc_ros.core.parameters import CONTROLLER
from esc_ros.files import write_atomically

FORMAT = "esc_ros-checkpoint"
VERSION = 2
READS = (1, VERSION)  # version 1 has the state's former names (base.FORMER_NAMES)
MUST_MATCH = FIXED_WHILE_RUNNING  # what shapes the state and its meaning


class CheckpointError(EscRosError, ValueError):
    """The checkpoint is unreadable or belongs to a different controller."""


def save_checkpoint(path: str | os.PathLike, controller: EscController) -> None:
    """Write to a temporary file in the same folder, fsync, then rename over ``path``."""
    path = Path(path)
    document = {"format": FORMAT, "version": VERSION, "config": controller.config.to_params(),
                "state": controller.get_state()}
    text = json.dumps(document, allow_nan=True)
    write_atomically(path, lambda stream: stream.write(text))


def load_checkpoint(path: str | os.PathLike, controller: EscController) -> None:
    """Restore ``controller`` from ``path``; CheckpointError (state untouched) if unusable."""
    path = Path(path)
    try:
        document = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise CheckpointError(f"state_file {path}: cannot be read ({error})") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise CheckpointError(f"state_file {path}: not an esc_ros checkpoint")
    version = document.get("version")
    if version not in READS:
        raise CheckpointError(f"state_file {path}: version {version!r}, this controller "
                              f"reads versions {', '.join(map(str, READS))}")
    saved = document.get("config", {})
    current = controller.config.to_params()
    for name in MUST_MATCH:
        # a parameter the saving version did not have yet was at its default there
        value = saved.get(name, CONTROLLER[name].default)
        if value != current[name]:
            raise CheckpointError(
                f"state_file {path}: made by a controller with {name} = {value!r}, "
                f"this one has {name} = {current[name]!r}"
            )
    before = controller.get_state()
    try:
        state = dict(document["state"])
        for key in ("theta_hat", "amplitude", "eta", "xi", "theta"):
            if not np.all(np.isfinite(state[key])):
                raise ValueError(f"{key} is not finite")
        controller.set_state(state)
    except (KeyError, TypeError, ValueError) as error:
        controller.set_state(before)
        raise CheckpointError(f"state_file {path}: incompatible state ({error})") from None
    controller.hold()  # resume bumplessly at the next sample
