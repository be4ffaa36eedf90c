"""Print the README's parameter tables from the schemas (the one source of truth): the robot
description every node declares (fjr_plant/description.py), then each node's own.

    python tools/param_tables.py > /tmp/tables.md
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fjr_common.params import Schema  # noqa: E402
from fjr_control.controller_config import CONTROLLER_SCHEMA  # noqa: E402
from fjr_plant.description import ROBOT_DESCRIPTION, ROBOT_DESCRIPTION_NAMES  # noqa: E402
from fjr_plant.plant_config import PLANT_SCHEMA  # noqa: E402

schemas = [PLANT_SCHEMA, CONTROLLER_SCHEMA]
try:
    from fjr_control.recorder_node import RECORDER_SCHEMA  # needs rclpy and the built messages
    schemas.append(RECORDER_SCHEMA)
except ImportError as e:
    print(f"(recorder table left out: {e})", file=sys.stderr)

print("#### the robot description (`/**`: plant, controller, recorder)\n")
print(Schema("robot", ROBOT_DESCRIPTION).markdown_table())
print()
for schema in schemas:
    print(f"#### `{schema.node}`\n")
    print(schema.markdown_table(skip=ROBOT_DESCRIPTION_NAMES))
    print()
