"""Write docs/parameters.md from the schemas (the one source of truth): the robot description
every node declares (fjr_plant/description.py), then the plant's, the controller's and the
recorder's own parameters.

    python tools/param_tables.py            # rewrite docs/parameters.md
    python tools/param_tables.py --check    # exit 1 if docs/parameters.md is not what it would write
    python tools/param_tables.py --stdout   # print it

The recorder's schema lives in fjr_control/recorder_node.py, which imports rclpy and the built
messages: run it inside tools/env.sh after `make build` (test/test_docs.py checks the file there).
"""
import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fjr_common.params import Schema
from fjr_control.controller_config import CONTROLLER_SCHEMA
from fjr_plant.description import ROBOT_DESCRIPTION, ROBOT_DESCRIPTION_NAMES
from fjr_plant.plant_config import PLANT_SCHEMA

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "parameters.md"

HEADER = """\
# Parameters

Generated from the schemas by `python tools/param_tables.py`; do not edit by hand
(`test/test_docs.py` fails when this file and the schemas disagree).

Every parameter is declared once, with its type, default, range and description: the robot
description in `ROBOT_DESCRIPTION` (`fjr_plant/description.py`; each constraint shape declares
its own entries in `fjr_plant/constraint.py`), each node's own in `PLANT_SCHEMA`
(`fjr_plant/plant_config.py`), `CONTROLLER_SCHEMA` (`fjr_control/controller_config.py`) and
`RECORDER_SCHEMA` (`fjr_control/recorder_node.py`). The nodes' `declare_parameter` calls, the
validation, the offline tools and these tables all come from them.

A parameter file gives the robot description once, in its `/**:` section, which rcl applies to
every node, and each node's own parameters in `/**/plant:`, `/**/controller:`, `/**/recorder:`.
Put the `/**:` section last: rcl keeps the command line's `-p name:=value` under `/**` too and
applies sections in file order, so a `/**:` section above `/**/plant:` would let the file's
plant values override `-p` (the nodes warn about it at start-up). A parameter with a ✓ in the
*live* column may be set on a running node.
"""


def recorder_schema() -> Schema:
    try:
        from fjr_control.recorder_node import RECORDER_SCHEMA
    except ImportError as e:
        raise SystemExit(f"param_tables: the recorder's schema (fjr_control/recorder_node.py) needs rclpy and the "
                         f"built fjr messages: run `make build` and `source tools/env.sh` first ({e})") from None
    return RECORDER_SCHEMA


def render() -> str:
    """The whole of docs/parameters.md."""
    parts = [HEADER, "## The robot description (`/**`: plant, controller, recorder)\n",
             Schema("robot", ROBOT_DESCRIPTION).markdown_table(), ""]
    for schema in (PLANT_SCHEMA, CONTROLLER_SCHEMA, recorder_schema()):
        parts += [f"## `{schema.node}` (`/**/{schema.node}`)\n",
                  schema.markdown_table(skip=ROBOT_DESCRIPTION_NAMES), ""]
    return "\n".join(parts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true", help="exit 1 if docs/parameters.md is out of date")
    mode.add_argument("--stdout", action="store_true", help="print instead of writing docs/parameters.md")
    args = ap.parse_args(argv)
    text = render()
    if args.stdout:
        sys.stdout.write(text)
    elif args.check:
        if not OUT.is_file() or OUT.read_text() != text:
            print(f"{OUT.relative_to(REPO)} is out of date: run python tools/param_tables.py", file=sys.stderr)
            return 1
    else:
        OUT.write_text(text)
        print(f"wrote {OUT.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
