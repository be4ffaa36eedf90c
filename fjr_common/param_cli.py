"""fjr-param: ``ros2 param get/set/list/describe/dump`` for a venv without ros2cli.

    fjr-param list /controller
    fjr-param get /controller psi
    fjr-param set /controller psi "[25.0, 22.0]"
    fjr-param describe /controller psi
    fjr-param dump /controller > controller.yaml      # loadable with --params-file

Installed as ``lib/fjr/param`` (``ros2 run fjr param ...``); from the venv, inside
``source tools/env.sh``: ``python -m fjr_common.param_cli ...``. Values are parsed as
``ros2 param set`` parses them (rclpy.parameter.get_parameter_value: a YAML scalar or
list, so ``25`` is an integer and ``25.0`` a double). A refused value prints the node's
reason and exits 1 (ros2 param set exits 0 there); a node not found within ``--timeout``
exits 3 with the ROS_DOMAIN_ID in use. ROS-only (imports rclpy).
"""

from __future__ import annotations

import argparse
import difflib
import sys

import yaml
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import PARAMETER_SEPARATOR_STRING, Parameter, get_parameter_value, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from .ros_cli import EXIT_FAILED, EXIT_OK, EXIT_USAGE, CliError, CliNode, absolute_name, add_common_arguments, run

PROG = "fjr-param"

# labels of `ros2 param get`
_GET_LABELS = {
    ParameterType.PARAMETER_BOOL: "Boolean value is:",
    ParameterType.PARAMETER_INTEGER: "Integer value is:",
    ParameterType.PARAMETER_DOUBLE: "Double value is:",
    ParameterType.PARAMETER_STRING: "String value is:",
    ParameterType.PARAMETER_BYTE_ARRAY: "Byte values are:",
    ParameterType.PARAMETER_BOOL_ARRAY: "Boolean values are:",
    ParameterType.PARAMETER_INTEGER_ARRAY: "Integer values are:",
    ParameterType.PARAMETER_DOUBLE_ARRAY: "Double values are:",
    ParameterType.PARAMETER_STRING_ARRAY: "String values are:",
}
_TYPE_NAMES = {t: Parameter.Type(t).name.lower().replace("_", " ") for t in _GET_LABELS}
_TYPE_NAMES[ParameterType.PARAMETER_NOT_SET] = "not set"
_INT_FOR_DOUBLE = {(ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_DOUBLE),
                   (ParameterType.PARAMETER_INTEGER_ARRAY, ParameterType.PARAMETER_DOUBLE_ARRAY)}


class Remote:
    """The parameter services of one node, found on the graph."""

    def __init__(self, cli: CliNode, node: str, timeout: float):
        self.cli, self.node, self.timeout = cli, absolute_name(node), timeout
        cli.wait_for_node(self.node, timeout)
        self.client = AsyncParameterClient(cli.node, self.node)
        c = self.client
        cli.wait_for_services(self.node, [c._list_parameter_client, c._get_parameter_client,
                                          c._set_parameter_client, c._describe_parameters_client,
                                          c._get_parameter_types_client], timeout, "parameter services")

    def call(self, future, what: str):
        return self.cli.result(future, f"{self.node}: {what}", self.timeout)

    def names(self) -> list[str]:
        return sorted(self.call(self.client.list_parameters(), "list_parameters").result.names)

    def values(self, names: list[str]) -> list:
        res = self.call(self.client.get_parameters(names), "get_parameters")
        if len(res.values) != len(names):       # rclpy answers nothing at all if one name is undeclared
            known = set(self.names())
            raise CliError(_not_declared(self.node, [n for n in names if n not in known] or names, known))
        return list(res.values)

    def types(self, names: list[str]) -> list[int]:
        return list(self.call(self.client.get_parameter_types(names), "get_parameter_types").types)


def _not_declared(node: str, missing: list[str], known) -> str:
    parts = []
    for name in missing:
        close = difflib.get_close_matches(name, list(known), n=1)
        parts.append(f"'{name}'" + (f" (did you mean '{close[0]}'?)" if close else ""))
    return f"{node} has no parameter {', '.join(parts)}; '{PROG} list {node}' lists them"


def _a(noun: str) -> str:
    return ("an " if noun[0] in "aeiou" else "a ") + noun


def _python(pvalue):
    v = parameter_value_to_python(pvalue)
    return [float(x) if pvalue.type == ParameterType.PARAMETER_DOUBLE_ARRAY else x for x in v] \
        if isinstance(v, list) else v


# --------------------------------------------------------------------------- verbs
def cmd_list(cli: CliNode, args) -> int:
    if args.node is None:
        cli.discover(args.spin_time)
        nodes = cli.nodes_with_service_type("rcl_interfaces/srv/ListParameters")
    else:
        nodes = [absolute_name(args.node)]
    for node in nodes:
        remote = Remote(cli, node, args.timeout)
        names = remote.names()
        print(f"{node}:")
        types = remote.types(names) if args.param_type and names else [None] * len(names)
        for name, t in zip(names, types):
            print(f"  {name}" + (f" (type: {_TYPE_NAMES.get(t, t)})" if t is not None else ""))
    return EXIT_OK


def cmd_get(cli: CliNode, args) -> int:
    remote = Remote(cli, args.node, args.timeout)
    for name in args.names:
        (pvalue,) = remote.values([name])
        if pvalue.type == ParameterType.PARAMETER_NOT_SET:
            raise CliError(_not_declared(remote.node, [name], remote.names()))
        text = _python(pvalue)
        prefix = f"{name}: " if len(args.names) > 1 else ""
        print(prefix + (str(text) if args.hide_type else f"{_GET_LABELS[pvalue.type]} {text}"))
    return EXIT_OK


def cmd_set(cli: CliNode, args) -> int:
    pairs = list(zip(args.pairs[::2], args.pairs[1::2]))
    remote = Remote(cli, args.node, args.timeout)
    failed = 0
    for name, text in pairs:
        pvalue = get_parameter_value(text)
        res = remote.call(remote.client.set_parameters([ParameterMsg(name=name, value=pvalue)]), "set_parameters")
        result = res.results[0]
        what = "Set parameter" + (f" {name}" if len(pairs) > 1 else "")
        if result.successful:
            print(f"{what} successful" + (f": {result.reason}" if result.reason else ""))
            continue
        failed += 1
        reason = result.reason or "no reason given"
        known = remote.names()
        if name not in known:
            reason += "; " + _not_declared(remote.node, [name], known)
        else:
            (declared,) = remote.types([name])
            if declared != pvalue.type:           # rclpy's reason names the types by number
                reason += f" ({name} is {_a(_TYPE_NAMES.get(declared, str(declared)))}, " \
                          f"{text} parsed as {_a(_TYPE_NAMES.get(pvalue.type, str(pvalue.type)))}"
                if (pvalue.type, declared) in _INT_FOR_DOUBLE:      # YAML: 25 is an integer, 25.0 a double
                    as_double = parameter_value_to_python(pvalue)
                    as_double = [float(x) for x in as_double] if isinstance(as_double, list) else float(as_double)
                    reason += f"; a double needs a decimal point: {as_double}"
                reason += ")"
        print(f"{PROG}: setting {name} on {remote.node} failed: {reason}", file=sys.stderr)
    return EXIT_FAILED if failed else EXIT_OK


def cmd_describe(cli: CliNode, args) -> int:
    remote = Remote(cli, args.node, args.timeout)
    known = remote.names()
    missing = [n for n in args.names if n not in known]
    if missing:
        raise CliError(_not_declared(remote.node, missing, known))
    res = remote.call(remote.client.describe_parameters(args.names), "describe_parameters")
    for d in res.descriptors:
        print(f"Parameter name: {d.name}")
        print(f"  Type: {_TYPE_NAMES.get(d.type, d.type)}")
        if d.description:
            print(f"  Description: {d.description}")
        lines = []
        if d.read_only:
            lines.append("    Read only: true")
        for r in d.floating_point_range:
            lines += [f"    Min value: {r.from_value}", f"    Max value: {r.to_value}"]
        for r in d.integer_range:
            lines += [f"    Min value: {r.from_value}", f"    Max value: {r.to_value}"]
        if d.additional_constraints:
            lines.append(f"    {d.additional_constraints}")
        if lines:
            print("  Constraints:")
            print("\n".join(lines))
    return EXIT_OK


def _insert(tree: dict, name: str, value) -> None:
    """``a.b.c`` → tree[a][b][c], as ``ros2 param dump`` nests parameter names."""
    head, sep, rest = name.partition(PARAMETER_SEPARATOR_STRING)
    if sep:
        _insert(tree.setdefault(head, {}), rest, value)
    else:
        tree[name] = value


def cmd_dump(cli: CliNode, args) -> int:
    remote = Remote(cli, args.node, args.timeout)
    names = remote.names()
    params: dict = {}
    for name, pvalue in zip(names, remote.values(names)):
        if pvalue.type != ParameterType.PARAMETER_NOT_SET:
            _insert(params, name, _python(pvalue))
    text = yaml.safe_dump({remote.node: {"ros__parameters": params}}, default_flow_style=False, sort_keys=True)
    if args.output:
        with open(args.output, "w") as fh:
            fh.write(text)
    else:
        sys.stdout.write(text)
    return EXIT_OK


# --------------------------------------------------------------------------- command line
def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Parameters of a running node, as 'ros2 param' "
                                "(which the ROS 2 PyPI wheels do not include). Exit 0 done, 1 refused, "
                                "2 bad command line, 3 node not found.")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    s = sub.add_parser("list", help="names of a node's parameters (of every node without NODE)")
    s.add_argument("node", nargs="?", metavar="NODE")
    s.add_argument("--param-type", action="store_true", help="print each parameter's type")
    add_common_arguments(s, listing=True)
    s.set_defaults(func=cmd_list)

    s = sub.add_parser("get", help="a parameter's value")
    s.add_argument("node", metavar="NODE")
    s.add_argument("names", nargs="+", metavar="NAME")
    s.add_argument("--hide-type", action="store_true", help="the value only")
    add_common_arguments(s)
    s.set_defaults(func=cmd_get)

    s = sub.add_parser("set", help="set parameters: NAME VALUE [NAME VALUE ...], VALUE as YAML ('[25.0, 22.0]')")
    s.add_argument("node", metavar="NODE")
    s.add_argument("pairs", nargs="+", metavar="NAME VALUE")
    add_common_arguments(s)
    s.set_defaults(func=cmd_set)

    s = sub.add_parser("describe", help="type, description, read-only and range of parameters")
    s.add_argument("node", metavar="NODE")
    s.add_argument("names", nargs="+", metavar="NAME")
    add_common_arguments(s)
    s.set_defaults(func=cmd_describe)

    s = sub.add_parser("dump", help="every parameter as a parameter file (YAML, for --params-file)")
    s.add_argument("node", metavar="NODE")
    s.add_argument("-o", "--output", metavar="FILE", help="write the file here instead of stdout")
    add_common_arguments(s)
    s.set_defaults(func=cmd_dump)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)

    def body(a) -> int:
        if getattr(a, "node", None) is not None:
            absolute_name(a.node)                 # a malformed name: refused before any ROS
        if a.verb == "set" and len(a.pairs) % 2:
            raise CliError(f"set takes NAME VALUE pairs; '{a.pairs[-1]}' has no value", EXIT_USAGE)
        with CliNode(PROG, "fjr_param") as cli:
            return a.func(cli, a)
    return run(PROG, body, args)


if __name__ == "__main__":
    sys.exit(main())
