"""Print the README's parameter tables from the schemas (the one source of truth).

    python tools/param_tables.py > /tmp/tables.md
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fjr_control.controller_config import CONTROLLER_SCHEMA  # noqa: E402
from fjr_plant.plant_config import PLANT_SCHEMA  # noqa: E402

for schema in (PLANT_SCHEMA, CONTROLLER_SCHEMA):
    print(f"#### `{schema.node}`\n")
    print(schema.markdown_table())
    print()
