"""Many offline runs at once (``esc_ros sweep``), ROS-free: the spec and its runs (spec.py),
what each run achieved (outcome.py), batches on a ``concurrent.futures`` executor with an
atomic CSV and resume (runner.py), the summary and figure (report.py)."""
