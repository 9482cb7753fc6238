"""``colcon build`` gives the layout ``ros2 run esc_ros <exe>`` uses, and the executables work.

There is no ros2 CLI here, so the test resolves an executable exactly as ``ros2 run`` does:
the package's prefix from the ament index (AMENT_PREFIX_PATH after sourcing the install's
setup.sh), then ``<prefix>/lib/esc_ros/<exe>``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory) -> Path:
    colcon = shutil.which("colcon") or str(Path(sys.executable).parent / "colcon")
    if not Path(colcon).exists():
        pytest.skip("colcon is not installed (pip install -r requirements-dev.txt)")
    base = tmp_path_factory.mktemp("colcon")
    result = subprocess.run(
        [colcon, "--log-base", str(base / "log"), "build", "--base-paths", str(REPO),
         "--build-base", str(base / "build"), "--install-base", str(base / "install")],
        capture_output=True, text=True, cwd=base,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return base / "install"


def _sourced(install: Path, env: dict[str, str], command: str) -> subprocess.CompletedProcess:
    """Run ``command`` in bash after sourcing the install, as a ROS user's shell would."""
    env = {**env, "AMENT_PREFIX_PATH": sys.prefix}
    return subprocess.run(["bash", "-c", f"source {install}/setup.sh && {command}"], env=env,
                          cwd=install,
                          capture_output=True, text=True, timeout=120)


def test_install_has_the_ament_layout(colcon_install):
    package = colcon_install / "esc_ros"
    assert (package / "share/ament_index/resource_index/packages/esc_ros").is_file()
    assert (package / "share/esc_ros/package.xml").is_file()
    assert (package / "share/esc_ros/config/example1_scheme2.yaml").is_file()
    assert (package / "share/esc_ros/foxglove/esc_ros.json").is_file()
    for exe in ("plant", "controller", "managed_controller", "recorder", "pair", "tune",
                "bridge", "esc_ros"):
        assert (package / "lib/esc_ros" / exe).stat().st_mode & 0o111, exe


def _lib(colcon_install, ros_env) -> Path:
    """Where ``ros2 run esc_ros X`` looks: the package prefix from the ament index."""
    find_prefix = (f"{sys.executable} -c \"from ament_index_python.packages import "
                   "get_package_prefix; print(get_package_prefix('esc_ros'))\"")
    prefix = _sourced(colcon_install, ros_env, find_prefix)
    assert prefix.returncode == 0, prefix.stderr
    lib = Path(prefix.stdout.strip()) / "lib" / "esc_ros"
    assert lib.parent.parent == colcon_install / "esc_ros"
    return lib


def test_executables_found_like_ros2_run_run_a_lockstep_pair(colcon_install, ros_env):
    lib = _lib(colcon_install, ros_env)
    module = _sourced(colcon_install, ros_env,
                      f"{sys.executable} -c 'import esc_ros; print(esc_ros.__file__)'")
    assert str(colcon_install) in module.stdout  # the installed copy, not the checkout
    config = colcon_install / "esc_ros/share/esc_ros/config/example1_scheme2.yaml"
    result = _sourced(
        colcon_install, ros_env,
        f"({lib}/controller --ros-args --params-file {config} -p use_sim_time:=true & "
        f"{lib}/plant --ros-args --params-file {config} -p duration:=20.0 "
        f"-p start_delay:=0.5; status=$?; kill -INT %1; wait %1; exit $status)",
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "done: 201 steps to t = 20.0 s" in result.stdout + result.stderr
    assert "Traceback" not in result.stdout + result.stderr


def test_the_installed_managed_controller_is_driven_by_lifecycle_calls(colcon_install, ros_env):
    lib = _lib(colcon_install, ros_env)
    config = colcon_install / "esc_ros/share/esc_ros/config/example1_scheme2.yaml"
    result = _sourced(
        colcon_install, ros_env,
        f"({lib}/managed_controller --ros-args --params-file {config} -p use_sim_time:=true & "
        f"{lib}/esc_ros lifecycle /controller configure activate && "
        f"{lib}/plant --ros-args --params-file {config} -p duration:=20.0; status=$?; "
        "kill -INT %1; wait %1; exit $status)",
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    assert "/controller: activate: inactive -> active" in output
    assert "done: 201 steps to t = 20.0 s" in output


def test_every_executable_answers_help_and_the_share_files_are_where_ros2_looks(
        colcon_install, ros_env, tmp_path):
    """``ros2 run esc_ros X --help`` for each executable, from the install space (not the
    checkout); ``ros2 param load`` and users' launch files take params files from
    share/esc_ros/config; and the sweep, a subpackage, runs from the install space too."""
    lib = _lib(colcon_install, ros_env)
    executables = sorted(path.name for path in lib.iterdir())
    assert {"plant", "controller", "recorder", "tune", "esc_ros"} <= set(executables)
    for exe in executables:
        result = _sourced(colcon_install, ros_env, f"{lib / exe} --help")
        assert result.returncode == 0, (exe, result.stdout + result.stderr)
        assert result.stdout.startswith("usage:"), (exe, result.stdout)
    share = colcon_install / "esc_ros" / "share" / "esc_ros"
    config = REPO / "esc_ros" / "config"
    for path in config.rglob("*.yaml"):
        assert (share / "config" / path.relative_to(config)).is_file(), path
    spec = tmp_path / "small.yaml"
    spec.write_text(f"base: {share / 'config' / 'example1_scheme2.yaml'}\nduration: 100\n"
                    "dt: 0.5\ngrid:\n  controller.gamma: [4.0, 8.0]\n")
    result = _sourced(colcon_install, ros_env,
                      f"{lib / 'esc_ros'} sweep {spec} -o {tmp_path / 'rows.csv'}")
    assert result.returncode == 0, result.stdout + result.stderr
    assert len((tmp_path / "rows.csv").read_text().splitlines()) == 3
