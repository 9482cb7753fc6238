# The rosdep keys package.xml may use, and how each requirements*.txt package is covered.
# Python keys read from ros/rosdistro rosdep/python.yaml at commit
# 000730dc5f916eb05b15d3f183bd1c17bf1b4722 (the ROS package keys are Jazzy packages, the ones
# the ros-jazzy-* wheels in requirements.txt install). test/test_manifest.py checks package.xml
# and the requirements files against this list; update both together.
rosdistro_commit: 000730dc5f916eb05b15d3f183bd1c17bf1b4722
python_keys:
  python3-numpy: numpy
  python3-scipy: scipy
  python3-yaml: pyyaml
  python3-matplotlib: matplotlib
  python3-filterpy-pip: filterpy
  python3-pytest: pytest
  python3-hypothesis: hypothesis
ros_packages:
  rclpy: ros-jazzy-rclpy
  std_msgs: ros-jazzy-std-msgs
  std_srvs: ros-jazzy-std-srvs
  rosgraph_msgs: ros-jazzy-rosgraph-msgs
  diagnostic_msgs: ros-jazzy-diagnostic-msgs
  lifecycle_msgs: ros-jazzy-lifecycle-msgs
  rcl_interfaces: ros-jazzy-rclpy  # comes with rclpy's wheel
  builtin_interfaces: ros-jazzy-rclpy
# requirements*.txt packages with no rosdep key at that commit: why, and how a ROS user gets them
no_key:
  mcap: "no rosdep key; pip install -r requirements.txt (a pure-Python wheel)"
  mcap-ros2-support: "no rosdep key; pip install -r requirements.txt (pure Python)"
  foxglove-sdk: "no rosdep key; pip install -r requirements.txt (the bridge's Foxglove SDK, a wheel with its Rust core; on a full ROS 2 install foxglove_bridge serves the same)"
  zstandard: "no rosdep key; a pip dependency of mcap, so it comes with it"
  rosbags: "test only, no rosdep key; pip install -r requirements-dev.txt"
  distributed: "an extra for esc_ros sweep --dask (pip install 'esc_ros[dask]'), tested on a LocalCluster; pip install -r requirements-dev.txt"
  dask: "comes with distributed (pinned beside it)"
  ruff: "lint only (not a test of the package), no rosdep key"
  py-spy: "profiling only (benchmarks/profile_lockstep.py), no rosdep key"
  build: "builds the sdist and the wheel for the install test (test/test_install.py) only"
  colcon-core: "the build tool itself (on a ROS machine it is already there)"
  colcon-ros: "the build tool itself"
  colcon-python-setup-py: "the build tool itself"
  cernml-extremum-seeking: "benchmark only (benchmarks/bench_tune.py: the ES users would pick instead), no rosdep key"
  pytest-xdist: "make test's two workers only: colcon test and a ROS machine run the same tests without it"
  execnet: "comes with pytest-xdist (pinned beside it)"
