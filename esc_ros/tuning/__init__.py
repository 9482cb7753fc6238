"""Tuning for a plant nobody has sized the gains for (``esc_ros tune``), ROS-free.

experiment.py decides theta sample by sample while the plant is probed; identify.py fits a
lag, a dead time and a map to what came back, and local_map.py the optimum from the steady
levels near the best; design.py sizes every controller parameter
from that model by stated rules; predict.py verifies and refines the design on the model
with the batch core; pipeline.py runs those in order; report.py writes the params file, the
report and the figure.
"""
