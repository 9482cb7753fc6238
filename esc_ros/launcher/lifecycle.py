"""``esc_ros lifecycle NODE [TRANSITION ...]``: drive a managed node with plain service calls.

What ``ros2 lifecycle get`` / ``ros2 lifecycle set`` do, for machines without the ``ros2``
CLI (a pip install): with no transition it prints the node's state and the transitions it
offers; otherwise it requests each transition in turn (by label: configure, activate,
deactivate, cleanup, shutdown) and stops at the first that fails. Exit status 0 when every
transition succeeded, 1 when one failed (the node's log says why), 2 when the node's
lifecycle services do not answer or a label is not a transition.
"""

from __future__ import annotations

import argparse
import os
import sys

TIMEOUT_S = 30.0


def _client(node, service_type, name: str, timeout: float):
    """A client of ``name`` once the service is there; TimeoutError naming it if not."""
    client = node.create_client(service_type, name)
    if not client.wait_for_service(timeout_sec=timeout):
        node_name = name.rsplit("/", 1)[0]
        raise TimeoutError(f"{name} does not answer (is {node_name} a managed node, on this "
                           "ROS_DOMAIN_ID?)")
    return client


def _call(node, client, request, timeout: float):
    import rclpy

    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    if not future.done():
        raise TimeoutError(f"{client.srv_name} did not answer within {timeout} s")
    return future.result()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="esc_ros lifecycle", description=__doc__.split("\n")[0])
    parser.add_argument("node", help="the managed node, e.g. /controller")
    parser.add_argument("transitions", nargs="*", help="labels, requested in this order")
    parser.add_argument("--timeout", type=float, default=TIMEOUT_S,
                        help="seconds to wait for the node's services")
    args = parser.parse_args(argv)
    unknown = [label for label in args.transitions if label not in LABELS]
    if unknown:
        print(f"esc_ros lifecycle: error: {', '.join(unknown)}: not a transition (one of "
              f"{', '.join(LABELS)})", file=sys.stderr)
        return 2
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

    import rclpy
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState

    node_name = "/" + args.node.strip("/")
    rclpy.init(args=[])
    node = rclpy.create_node(f"esc_ros_lifecycle_{os.getpid()}")
    try:
        get_state = _client(node, GetState, f"{node_name}/get_state", args.timeout)
        if not args.transitions:
            state = _call(node, get_state, GetState.Request(), args.timeout).current_state
            offered = _call(node, _client(
                node, GetAvailableTransitions, f"{node_name}/get_available_transitions",
                args.timeout), GetAvailableTransitions.Request(), args.timeout)
            print(f"{node_name}: {state.label}; transitions: "
                  f"{', '.join(t.transition.label for t in offered.available_transitions)}")
            return 0
        change = _client(node, ChangeState, f"{node_name}/change_state", args.timeout)
        for label in args.transitions:
            before = _call(node, get_state, GetState.Request(), args.timeout).current_state
            response = _call(node, change, ChangeState.Request(
                transition=Transition(label=label)), args.timeout)
            # after shutdown the node exits: its state is the one a shutdown ends in
            after = "finalized" if label == "shutdown" and response.success else _call(
                node, get_state, GetState.Request(), args.timeout).current_state.label
            if not response.success:
                print(f"esc_ros lifecycle: {label} failed ({node_name} is {after}; its log "
                      "says why)", file=sys.stderr)
                return 1
            print(f"{node_name}: {label}: {before.label} -> {after}")
        return 0
    except TimeoutError as error:
        print(f"esc_ros lifecycle: error: {error}", file=sys.stderr)
        return 2
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


LABELS = ("configure", "activate", "deactivate", "cleanup", "shutdown")


if __name__ == "__main__":
    sys.exit(main())
