"""Starting our nodes as processes, since there is no ``ros2 launch`` here: the lockstep
session (demo, tests, benchmarks) and two hosts in network namespaces."""
