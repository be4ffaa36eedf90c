"""What ``fjr-param`` and ``fjr-lifecycle`` share: a short-lived rclpy node that finds a node on the graph.

``ros2cli`` (the ``ros2`` command) does not come with the ROS 2 PyPI wheels, so
``ros2 param`` and ``ros2 lifecycle`` cannot be run from the venv; the two tools
(fjr_common/param_cli.py, fjr_common/lifecycle_cli.py) mirror them for our nodes with
rclpy's parameter client and the lifecycle services. A node that does not show up within
the timeout is one line on stderr naming the node, the ROS_DOMAIN_ID and the discovery
range in use (a shell that did not export the node's ROS_DOMAIN_ID is the usual cause),
and exit :data:`EXIT_NOT_FOUND`. ROS-only (imports rclpy).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Callable

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

__all__ = ["EXIT_OK", "EXIT_FAILED", "EXIT_USAGE", "EXIT_NOT_FOUND", "CliError", "NodeNotFound", "CliNode",
           "absolute_name", "add_common_arguments", "run"]

EXIT_OK = 0
EXIT_FAILED = 1          # the node refused (parameter, transition) or a service call did not answer
EXIT_USAGE = 2           # argparse's own code for a bad command line
EXIT_NOT_FOUND = 3       # the node is not on the graph, or does not offer the services

DEFAULT_TIMEOUT_S = 5.0
DEFAULT_SPIN_TIME_S = 1.0


class CliError(Exception):
    """A failure to report as one line on stderr, with an exit code."""

    def __init__(self, message: str, code: int = EXIT_FAILED):
        super().__init__(message)
        self.code = code


class NodeNotFound(CliError):
    def __init__(self, message: str):
        super().__init__(message, EXIT_NOT_FOUND)


def absolute_name(name: str) -> str:
    """``controller`` → ``/controller``; ``/ns/controller`` unchanged. An empty or malformed name is refused."""
    if not name or name.strip("/") == "" or "//" in name or name.endswith("/"):
        raise CliError(f"'{name}' is not a node name (e.g. /controller)", EXIT_USAGE)
    return name if name.startswith("/") else "/" + name


def domain_description(context: Context) -> str:
    """``ROS_DOMAIN_ID=7, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` as this process uses them."""
    env = os.environ.get("ROS_DOMAIN_ID")
    domain = context.get_domain_id()
    ids = f"ROS_DOMAIN_ID={domain}" + ("" if env else " (ROS_DOMAIN_ID not set, so the default)")
    rng = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") or "not set (SUBNET)"
    return f"{ids}, ROS_AUTOMATIC_DISCOVERY_RANGE={rng}"


class CliNode:
    """An rclpy node in its own context for one command; ``close()`` (or ``with``) releases it."""

    def __init__(self, prog: str, name: str):
        self.prog = prog
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        # hidden (leading underscore), as ros2cli's nodes are: not listed by `nodes`
        self.node = rclpy.create_node(f"_{name}_{os.getpid()}", context=self.context,
                                      start_parameter_services=False, enable_rosout=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def __enter__(self) -> CliNode:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    # ----------------------------------------------------------------- waiting
    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``predicate()`` holds (True) or ``timeout`` s pass (False)."""
        end = time.monotonic() + timeout
        while not predicate():
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(left, 0.05))
        return True

    def result(self, future, what: str, timeout: float):
        """The result of a service call's future; CliError if it does not complete within ``timeout``."""
        if not self.spin_until(future.done, timeout):
            future.cancel()
            raise CliError(f"{what}: no answer within {timeout:g} s")
        if future.exception() is not None:
            raise CliError(f"{what}: {future.exception()}")
        return future.result()

    # ----------------------------------------------------------------- the graph
    def node_names(self, include_hidden: bool = False) -> list[str]:
        """Full names of the nodes on the graph, sorted."""
        names = []
        for name, ns in self.node.get_node_names_and_namespaces():
            if not include_hidden and name.startswith("_"):
                continue
            names.append(("" if ns == "/" else ns) + "/" + name)
        return sorted(set(names))

    def wait_for_node(self, full_name: str, timeout: float) -> None:
        """Return once ``full_name`` is on the graph; NodeNotFound naming it and the domain otherwise."""
        if self.spin_until(lambda: full_name in self.node_names(include_hidden=True), timeout):
            return
        seen = self.node_names()
        raise NodeNotFound(
            f"node {full_name} not found within {timeout:g} s on {domain_description(self.context)}; "
            + (f"nodes seen: {', '.join(seen)}" if seen else "no node seen at all")
            + ". Is this shell's ROS_DOMAIN_ID the one the node was started with?")

    def wait_for_services(self, full_name: str, clients: list, timeout: float, what: str) -> None:
        """Return once every client's service is ready; NodeNotFound naming the missing ones otherwise."""
        if self.spin_until(lambda: all(c.service_is_ready() for c in clients), timeout):
            return
        missing = [c.srv_name for c in clients if not c.service_is_ready()]
        raise NodeNotFound(f"node {full_name} is on the graph but offers no {what} within {timeout:g} s "
                           f"(missing: {', '.join(missing)})")

    def nodes_with_service_type(self, srv_type: str) -> list[str]:
        """Full names of the (visible) nodes that offer a service of type ``srv_type``."""
        found = []
        for name, ns in self.node.get_node_names_and_namespaces():
            if name.startswith("_"):
                continue
            types = self.node.get_service_names_and_types_by_node(name, ns)
            if any(srv_type in t for _, t in types):
                found.append(("" if ns == "/" else ns) + "/" + name)
        return sorted(set(found))

    def discover(self, seconds: float) -> None:
        """Spin for ``seconds`` so that discovery fills the graph before it is listed.

        ros2cli asks its daemon, which already knows the graph; a fresh node starts cold
        (``ros2 ... --no-daemon`` spins the same way, its ``--spin-time``).
        """
        self.spin_until(lambda: False, seconds)


def add_common_arguments(parser: argparse.ArgumentParser, listing: bool = False) -> None:
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                        help=f"seconds to wait for the node and for each answer (default {DEFAULT_TIMEOUT_S:g})")
    if listing:
        parser.add_argument("--spin-time", type=float, default=DEFAULT_SPIN_TIME_S, metavar="S",
                            help="seconds of discovery before listing every node "
                                 f"(default {DEFAULT_SPIN_TIME_S:g}; as ros2's --spin-time)")


def run(prog: str, main: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """Run ``main(args)``; a CliError is one line ``<prog>: <message>`` on stderr and its exit code."""
    for opt in ("timeout", "spin_time"):
        if getattr(args, opt, 1.0) <= 0:
            print(f"{prog}: --{opt.replace('_', '-')} must be > 0 s, got {getattr(args, opt):g}", file=sys.stderr)
            return EXIT_USAGE
    try:
        return main(args)
    except CliError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:                 # `fjr-param list | head`: the reader is gone
        sys.stderr.close()
        return EXIT_OK
