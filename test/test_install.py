"""The plain pip install the README offers, on built artifacts, never on the source tree.

The rest of the suite runs from an editable install, which finds every folder on disk: a
folder that ``find_packages`` leaves out (one without ``__init__.py``) passes every other
test and is missing for everyone who installs the package. Here the sdist and the wheel are
built from the checkout as a release would build them, the wheel built from the sdist must
hold the same files, and that wheel goes into a fresh venv with the pinned requirements; then,
from an empty folder (no source tree on the path), every module of the checkout imports from
the venv, every console script and every ``esc_ros`` subcommand answers ``--help``, and a
short simulate, sweep and ``tune --from`` run to the end on the shipped files the package
finds itself. ``test_colcon.py`` does the same for a colcon install space.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("esc_ros", "plant_sim", "esc_common")
pytestmark = pytest.mark.xdist_group("install")  # one venv, on one worker


def source_modules() -> list[str]:
    """Every module of the checkout's packages, as the source tree has them."""
    return sorted(".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(
        ".__init__") for package in PACKAGES for path in (REPO / package).rglob("*.py"))


def test_every_folder_of_code_is_a_package():
    """find_packages takes only folders with an __init__.py: a folder of modules without one
    is left out of every built distribution (the defect of esc_ros/sweep)."""
    folders = {path.parent for package in PACKAGES for path in (REPO / package).rglob("*.py")}
    missing = sorted(str(f.relative_to(REPO)) for f in folders if not (f / "__init__.py").exists())
    assert not missing, f"folders of code without __init__.py: {missing}"


@dataclass(frozen=True)
class Installed:
    venv: Path
    env: dict[str, str]
    elsewhere: Path  # an empty folder to run from
    wheel: Path

    def run(self, *command: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
        return subprocess.run(command, capture_output=True, text=True, env=self.env,
                              cwd=self.elsewhere, timeout=timeout, stdin=subprocess.DEVNULL)

    def esc_ros(self, *arguments: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
        return self.run(str(self.venv / "bin" / "esc_ros"), *arguments, timeout=timeout)


def _wheel(source: Path, folder: Path) -> Path:
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w",
                    str(folder), str(source)], check=True, capture_output=True)
    (wheel,) = folder.glob("esc_ros-*.whl")
    return wheel


def _contents(wheel: Path) -> dict[str, bytes]:
    """The wheel's files but its own records (which name the build's dist-info)."""
    with zipfile.ZipFile(wheel) as archive:
        return {name: archive.read(name) for name in archive.namelist()
                if not name.endswith((".dist-info/RECORD", ".dist-info/WHEEL"))}


@pytest.fixture(scope="session")  # built once: other modules' tests may run between these
def installed(tmp_path_factory) -> Installed:
    base = tmp_path_factory.mktemp("install")
    sdist_folder = base / "sdist"
    subprocess.run([sys.executable, "-m", "build", "--sdist", "--outdir", str(sdist_folder),
                    str(REPO)], check=True, capture_output=True)
    (sdist,) = sdist_folder.glob("esc_ros-*.tar.gz")
    from_checkout = _wheel(REPO, base / "wheel_checkout")
    from_sdist = _wheel(sdist, base / "wheel_sdist")
    assert _contents(from_sdist) == _contents(from_checkout), \
        "the sdist does not build the wheel the checkout builds"
    venv = base / "venv"
    subprocess.run([getattr(sys, "_base_executable", sys.executable), "-m", "venv", str(venv)],
                   check=True)
    result = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet",
                             "-r", str(REPO / "requirements.txt"), str(from_sdist)],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    from esc_ros.launcher.processes import local_ros_environment

    env = {key: value for key, value in local_ros_environment().items()
           if key not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}:{env['PATH']}"
    env["AMENT_PREFIX_PATH"] = str(venv)
    elsewhere = base / "elsewhere"
    elsewhere.mkdir()
    return Installed(venv, env, elsewhere, from_sdist)


def test_every_module_of_the_checkout_imports_from_the_installed_package(installed):
    script = ("import importlib, json, sys\nfound = {}\nfor name in sys.argv[1:]:\n"
              "    try:\n        found[name] = importlib.import_module(name).__file__\n"
              "    except Exception as error:\n        found[name] = f'FAILED {error!r}'\n"
              "print(json.dumps(found))")
    result = installed.run(str(installed.venv / "bin" / "python"), "-c", script,
                           *source_modules())
    assert result.returncode == 0, result.stderr
    found = json.loads(result.stdout)
    site = str(installed.venv / "lib")
    wrong = {name: where for name, where in found.items() if not where.startswith(site)}
    assert not wrong, f"not imported from the installed package: {wrong}"


def _console_scripts(wheel: Path) -> list[str]:
    with zipfile.ZipFile(wheel) as archive:
        (entry_points,) = [n for n in archive.namelist() if n.endswith("entry_points.txt")]
        text = archive.read(entry_points).decode()
    section = text.split("[console_scripts]", 1)[1].split("\n[", 1)[0]
    return sorted(line.split("=")[0].strip() for line in section.splitlines() if "=" in line)


def test_every_console_script_and_subcommand_answers_help_starting_nothing(installed):
    scripts = _console_scripts(installed.wheel)
    assert {"esc_ros", "controller", "plant", "recorder", "tune"} <= set(scripts)
    for script in scripts:
        for flag in ("--help", "-h"):
            result = installed.run(str(installed.venv / "bin" / script), flag, timeout=60)
            assert result.returncode == 0, (script, flag, result.stdout + result.stderr)
            assert result.stdout.startswith("usage:"), (script, result.stdout)
            if script != "esc_ros":  # a node: every parameter of its table, one line each
                assert "parameters of the" in result.stdout and "default" in result.stdout
    usage = installed.esc_ros("--help").stdout
    subcommands = re.search(r"\{([a-z_,-]+)\}", usage).group(1).split(",")
    assert {"simulate", "sweep", "tune", "verify", "replay", "plot"} <= set(subcommands)
    for subcommand in subcommands:
        result = installed.esc_ros(subcommand, "--help", timeout=60)
        assert result.returncode == 0, (subcommand, result.stdout + result.stderr)
        assert result.stdout.startswith("usage:"), (subcommand, result.stdout)
        assert "Traceback" not in result.stdout + result.stderr


def test_the_shipped_files_are_found_through_the_installed_package(installed):
    layout = installed.esc_ros("layout")
    assert layout.returncode == 0 and json.loads(layout.stdout), layout.stderr
    share = installed.venv / "share" / "esc_ros"
    for name in (p.relative_to(REPO / "esc_ros" / "config")
                 for p in (REPO / "esc_ros" / "config").rglob("*.yaml")):
        assert (share / "config" / name).is_file(), name
    assert (share / "foxglove" / "esc_ros.json").is_file()
    assert (installed.venv / "share/ament_index/resource_index/packages/esc_ros").is_file()
    run = installed.esc_ros("simulate", "--example", "1", "--duration", "100", "--out",
                            "sim.mcap")
    assert run.returncode == 0, run.stderr
    verify = installed.esc_ros("verify", "sim.mcap")
    assert verify.returncode == 0 and "theta*" in verify.stdout, verify.stdout + verify.stderr


def test_a_sweep_runs_from_an_install_on_the_shipped_base_file(installed):
    (installed.elsewhere / "small.yaml").write_text(
        "base: esc_ros/config/example1_scheme2.yaml\nduration: 300\ndt: 0.5\n"
        "grid:\n  controller.gamma: [4.0, 8.0]\nseeds: 2\n")
    result = installed.esc_ros("sweep", "small.yaml", "-o", "rows.csv")
    assert result.returncode == 0, result.stderr
    rows = (installed.elsewhere / "rows.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 and rows[0].startswith("run,")


def _experiment_recording(path: Path) -> None:
    """The tune's experiment on the valve (tune_plants.py) as a recording of /theta and /y,
    made with the checkout's code: each theta logged with the y it answers."""
    from tune_plants import PLANTS, run_experiment

    from esc_ros.recording.schemas import FLOAT64, encode_float64
    from esc_ros.recording.writer import BagWriter

    experiment = run_experiment(PLANTS["valve"])
    t, theta, y = experiment.samples()
    with BagWriter(path) as writer:
        for topic in ("/y", "/theta"):
            writer.add_topic(topic, FLOAT64)
        for t_k, theta_k, y_k in zip(t, theta, y, strict=True):
            writer.write("/y", int(round(t_k * 1e9)), encode_float64(float(y_k)))
            writer.write("/theta", int(round(t_k * 1e9)) + 1, encode_float64(float(theta_k)))


def test_tune_from_a_recording_gives_the_checkout_s_file_from_an_install(installed, tmp_path):
    recording = tmp_path / "experiment.mcap"
    _experiment_recording(recording)
    arguments = ("tune", "--from", str(recording), "--theta-min", "0.2", "--theta-max", "1.2",
                 "-o", "tuned.yaml")
    result = installed.esc_ros(*arguments)
    assert result.returncode == 0, result.stderr
    assert "tuned: theta_hat0 = " in result.stdout
    reference = subprocess.run([sys.executable, "-m", "esc_ros.cli", *arguments], cwd=tmp_path,
                               capture_output=True, text=True)
    assert reference.returncode == 0, reference.stderr
    for suffix in (".yaml", ".md", ".json"):  # the same bytes from two processes
        assert (installed.elsewhere / "tuned").with_suffix(suffix).read_bytes() == \
            (tmp_path / "tuned").with_suffix(suffix).read_bytes(), suffix
