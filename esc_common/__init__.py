"""What esc_ros and plant_sim share, so neither imports the other for it: the package's one
base exception (``errors``) and the parameter-table machinery (``parameters``). Pure Python,
no ROS."""
