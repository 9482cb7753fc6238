"""The one base exception of esc_ros and plant_sim: every error a user can meet derives from
it (and from the builtin it is a kind of: ValueError for bad input, OSError for the disk), so
a caller of the library catches ``EscRosError`` once; the CLI maps each to one line and its
exit code."""


class EscRosError(Exception):
    """An error of esc_ros: its message is the one line to show, naming what to change."""
