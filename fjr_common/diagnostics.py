"""Node health on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray), as ROS tools expect.

One status per node, published at 1 Hz from a timer that the loop serves between control
steps (housekeeping): level OK, WARN or ERROR with a one-line message saying why, and the
node's counters as key/value pairs — what ``rqt_robot_monitor`` and aggregators read.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

__all__ = ["Diagnostics", "OK", "WARN", "ERROR"]

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
PERIOD_S = 1.0


class Diagnostics:
    """Publish ``report() -> (level, message, {key: value})`` as one DiagnosticStatus every second."""

    def __init__(self, node, hardware_id: str, report):
        self._node = node
        self._report = report
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._status = DiagnosticStatus(name=f"fjr: {node.get_fully_qualified_name()}", hardware_id=hardware_id)
        self._msg = DiagnosticArray(status=[self._status])
        self.last: tuple | None = None
        node.create_timer(PERIOD_S, self.publish)

    def publish(self) -> None:
        level, message, values = self._report()
        st = self._status
        st.level, st.message = level, message
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        self._msg.header.stamp = self._node.get_clock().now().to_msg()
        self.last = (level, message, values)
        self._pub.publish(self._msg)
