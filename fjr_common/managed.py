"""What the plant and the controller share as managed nodes (rclpy.lifecycle).

:class:`ManagedLoopNode` declares and validates a schema's parameters (a bad file stops the
start), creates the node's loop (fjr_common/rt_loop.py) and its publishing, and maps
``on_configure`` to the subclass's ``_configure`` (a ParameterError fails the transition,
logged when managed). ``managed: false`` configures and activates at once
(:meth:`start_unmanaged`), so ``ros2 run`` behaves as a plain node.
"""

from __future__ import annotations

import json
from pathlib import Path

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.task import Future

from .params import ParameterError, Schema
from .ros_params import declare_schema_parameters
from .rt_loop import Loop, Publishing

__all__ = ["ManagedLoopNode", "TransitionCallbackReturn"]


class ManagedLoopNode(LifecycleNode):
    """A lifecycle node with a schema, a loop and publishing; subclasses implement ``_configure``."""

    def __init__(self, name: str, schema: Schema, **kwargs):
        super().__init__(name, **kwargs)
        self.values = declare_schema_parameters(self, schema)   # a bad file: exit 2 here
        self.loop = Loop(self, self.values["loop"])   # serves the lifecycle and parameter services too
        self._pub = Publishing(self)
        #: Completed with the exit code when the node must stop (duration reached, a failed check, shutdown).
        self.done = Future()
        self.failure: Exception | None = None
        self._configured = self._active = False

    def start_unmanaged(self) -> None:
        """``managed: false``: configure and activate at once (a configure failure is raised)."""
        if not self.values["managed"]:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise self.failure or ParameterError(f"{self.get_name()}: configuration failed")
            self.trigger_activate()

    def _configure(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def stats(self) -> dict:  # pragma: no cover - interface
        """The loop's counts and timing (written to ``stats_path`` at exit)."""
        raise NotImplementedError

    def write_stats(self) -> None:
        """:meth:`stats` as JSON to ``stats_path`` (if set; folders created)."""
        path = self.values["stats_path"]
        if path:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(json.dumps(self.stats(), indent=2) + "\n")

    def _release(self, publishers, what: str) -> TransitionCallbackReturn:
        """A lifecycle cleanup: the hot-path subscriptions and ``publishers`` destroyed."""
        self.loop.unsubscribe_all()
        for pub in publishers:
            if pub is not None:
                self.destroy_publisher(pub)
        self._configured = False
        self.get_logger().info(f"cleaned up: {what} released")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self._active = False
        if not self.done.done():
            self.done.set_result(0)
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state) -> TransitionCallbackReturn:
        try:
            self._configure()
        except ParameterError as e:
            self.failure = e
            if self.values["managed"]:           # else the start fails with it: one line, exit 2
                self.get_logger().error(f"configure failed: {e}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS
