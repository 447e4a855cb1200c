"""`make demo`: the end-to-end job. Placeholder until the tracker node lands."""

import sys

MISSING = [
    "tracker_node (issue: tracker_node, bag replay and make demo)",
    "bag_player and pose_recorder",
    "a shipped checkpoint (issue: training)",
]


def main() -> int:
    """Say what the demo will run and what is still missing."""
    print("remote_ros demo: not runnable yet. Still missing:")
    for item in MISSING:
        print(f"  - {item}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
