"""MCAP recording in the rosbag2 ``ros2`` profile: schemas, writing, reading."""
