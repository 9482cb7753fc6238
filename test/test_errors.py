"""One base exception for every error of esc_ros and plant_sim (esc_common.errors.EscRosError),
each also the builtin kind it is, so ``except ValueError`` callers keep working."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import esc_common
import esc_ros
import plant_sim
from esc_common.errors import EscRosError
from esc_ros.cli import main


def test_every_exception_the_package_defines_derives_from_its_base():
    defined = {}
    for module in [module for package in (esc_ros, plant_sim, esc_common)
                   for module in pkgutil.walk_packages(package.__path__, package.__name__ + ".")]:
        loaded = importlib.import_module(module.name)
        for name, value in vars(loaded).items():
            if inspect.isclass(value) and issubclass(value, BaseException) and \
                    value.__module__ == loaded.__name__:
                defined[f"{loaded.__name__}.{name}"] = value
    assert len(defined) >= 18, sorted(defined)  # the walk found them
    outside = sorted(name for name, kind in defined.items()
                     if kind is not EscRosError and not issubclass(kind, EscRosError))
    assert not outside, f"not derived from EscRosError: {outside}"


def test_a_caller_catches_a_bad_parameter_and_a_bad_file_as_one_kind(tmp_path):
    from esc_ros.core import EscConfig
    from esc_ros.recording.reader import read_run

    caught = []
    for attempt in (lambda: EscConfig.from_params({"scheme": "nonsense"}),
                    lambda: read_run(tmp_path / "missing.mcap")):
        try:
            attempt()
        except EscRosError as error:
            caught.append(type(error).__name__)
    assert caught == ["ConfigError", "RunReadError"]


def test_the_cli_says_a_package_error_in_one_line(capsys, tmp_path):
    assert main(["verify", str(tmp_path / "missing.mcap")]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and error[0].startswith("esc_ros verify: error: ")
