"""fjr-lifecycle: ``ros2 lifecycle nodes/get/list/set`` for a venv without ros2cli.

    fjr-lifecycle nodes                         # the managed nodes on the graph
    fjr-lifecycle get /controller               # inactive [2]
    fjr-lifecycle list /controller              # the transitions available now
    fjr-lifecycle set /controller deactivate    # a transition by label or id

Installed as ``lib/fjr/lifecycle`` (``ros2 run fjr lifecycle ...``); from the venv, inside
``source tools/env.sh``: ``python -m fjr_common.lifecycle_cli ...``. It calls the node's
``lifecycle_msgs`` services (``get_state``, ``get_available_transitions``,
``change_state``). A refused or unknown transition exits 1 (a failed one names the state
the node is in afterwards; ``ChangeState`` carries no reason, the node logs it); a node
not found within ``--timeout`` exits 3 with the ROS_DOMAIN_ID in use. ROS-only.
"""

from __future__ import annotations

import argparse
import sys

from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState

from .ros_cli import EXIT_FAILED, EXIT_OK, CliError, CliNode, absolute_name, add_common_arguments, run

PROG = "fjr-lifecycle"
GET_STATE_TYPE = "lifecycle_msgs/srv/GetState"


class Managed:
    """The lifecycle services of one node, found on the graph."""

    def __init__(self, cli: CliNode, node: str, timeout: float):
        self.cli, self.node, self.timeout = cli, absolute_name(node), timeout
        cli.wait_for_node(self.node, timeout)
        self.get_state = cli.node.create_client(GetState, f"{self.node}/get_state")
        self.transitions = cli.node.create_client(GetAvailableTransitions, f"{self.node}/get_available_transitions")
        self.change_state = cli.node.create_client(ChangeState, f"{self.node}/change_state")
        cli.wait_for_services(self.node, [self.get_state, self.transitions, self.change_state], timeout,
                              "lifecycle services (is it a managed node?)")

    def call(self, client, request, what: str):
        return self.cli.result(client.call_async(request), f"{self.node}: {what}", self.timeout)

    def state(self):
        return self.call(self.get_state, GetState.Request(), "get_state").current_state

    def available(self) -> list:
        return list(self.call(self.transitions, GetAvailableTransitions.Request(),
                              "get_available_transitions").available_transitions)


def _state(s) -> str:
    return f"{s.label} [{s.id}]"


def cmd_nodes(cli: CliNode, args) -> int:
    cli.discover(args.spin_time)
    for node in cli.nodes_with_service_type(GET_STATE_TYPE):
        print(node)
    return EXIT_OK


def cmd_get(cli: CliNode, args) -> int:
    if args.node is None:
        cli.discover(args.spin_time)
        for node in cli.nodes_with_service_type(GET_STATE_TYPE):
            print(f"{node}: {_state(Managed(cli, node, args.timeout).state())}")
    else:
        print(_state(Managed(cli, args.node, args.timeout).state()))
    return EXIT_OK


def cmd_list(cli: CliNode, args) -> int:
    for t in Managed(cli, args.node, args.timeout).available():
        print(f"- {t.transition.label} [{t.transition.id}]\n\tStart: {t.start_state.label}\n"
              f"\tGoal: {t.goal_state.label}")
    return EXIT_OK


def cmd_set(cli: CliNode, args) -> int:
    m = Managed(cli, args.node, args.timeout)
    available = m.available()
    # by label, then by id (as ros2 lifecycle set)
    chosen = next((t.transition for t in available if t.transition.label == args.transition), None) \
        or next((t.transition for t in available if str(t.transition.id) == args.transition), None)
    if chosen is None:
        now = m.state()
        options = "; ".join(f"{t.transition.label} [{t.transition.id}]" for t in available) or "none"
        raise CliError(f"{m.node} is {_state(now)}: no transition '{args.transition}' from there "
                       f"(available: {options})")
    res = m.call(m.change_state, ChangeState.Request(transition=chosen), "change_state")
    if res.success:
        print("Transitioning successful")
        return EXIT_OK
    now = m.state()
    print(f"{PROG}: transition {chosen.label} of {m.node} failed; it is now {_state(now)} "
          "(the node's log says why)", file=sys.stderr)
    return EXIT_FAILED


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Lifecycle of managed nodes, as 'ros2 lifecycle' "
                                "(which the ROS 2 PyPI wheels do not include). Exit 0 done, 1 refused, "
                                "2 bad command line, 3 node not found.")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    s = sub.add_parser("nodes", help="the nodes that offer the lifecycle services")
    add_common_arguments(s, listing=True)
    s.set_defaults(func=cmd_nodes)

    s = sub.add_parser("get", help="a node's current state (of every managed node without NODE)")
    s.add_argument("node", nargs="?", metavar="NODE")
    add_common_arguments(s, listing=True)
    s.set_defaults(func=cmd_get)

    s = sub.add_parser("list", help="the transitions available from the node's current state")
    s.add_argument("node", metavar="NODE")
    add_common_arguments(s)
    s.set_defaults(func=cmd_list)

    s = sub.add_parser("set", help="trigger a transition (label or id: configure, activate, deactivate, "
                       "cleanup, shutdown, ...)")
    s.add_argument("node", metavar="NODE")
    s.add_argument("transition", metavar="TRANSITION")
    add_common_arguments(s)
    s.set_defaults(func=cmd_set)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)

    def body(a) -> int:
        if getattr(a, "node", None) is not None:
            absolute_name(a.node)                 # a malformed name: refused before any ROS
        with CliNode(PROG, "fjr_lifecycle") as cli:
            return a.func(cli, a)
    return run(PROG, body, args)


if __name__ == "__main__":
    sys.exit(main())
