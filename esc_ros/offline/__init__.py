"""The offline room: the closed loop stepped in plain Python (``loop``: one controller and
plant, or a batch of each), and its samples recorded as a live run's bag (``records``). The
ROS nodes, the recording layer and the analysis never import it; ``esc_ros simulate``,
``esc_ros sweep`` and the tune's verification do."""
