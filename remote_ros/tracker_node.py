"""Placeholder for the tracker node executable (the node issue makes it real)."""

import sys


def main(args: list[str] | None = None) -> int:
    """Print usage: the node itself is not built yet."""
    print("usage: ros2 run remote_ros tracker_node  (the tracker node is not implemented yet)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
