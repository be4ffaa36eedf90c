"""The docs travel with the code and stay in step with it.

* docs/parameters.md is exactly what tools/param_tables.py writes from the schemas now, and each
  of its tables has as many cells in every row as in its header (a ``|`` inside a cell is escaped).
"""

from __future__ import annotations

import importlib.util
import re

import pytest

from conftest import REPO


def _param_tables():
    pytest.importorskip("rclpy")
    try:
        import fjr_control.recorder_node  # noqa: F401 - RECORDER_SCHEMA's module: needs the built messages
    except ImportError as e:
        pytest.skip(f"recorder not importable: {e}")
    spec = importlib.util.spec_from_file_location("param_tables", REPO / "tools" / "param_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_parameters_md_is_what_the_schemas_generate():
    tables = _param_tables()
    committed = (REPO / "docs" / "parameters.md").read_text()
    assert committed == tables.render(), "docs/parameters.md is out of date: run python tools/param_tables.py"
    # each table lists its schema's parameters once each: the description's, then each node's others
    from fjr_control.recorder_node import RECORDER_SCHEMA
    from fjr_plant.description import ROBOT_DESCRIPTION_NAMES

    sections = committed.split("\n## ")[1:]
    assert len(sections) == 4, [s.splitlines()[0] for s in sections]
    expected = [set(ROBOT_DESCRIPTION_NAMES)] + [set(s.by_name) - ROBOT_DESCRIPTION_NAMES for s in
                                                 (tables.PLANT_SCHEMA, tables.CONTROLLER_SCHEMA, RECORDER_SCHEMA)]
    for section, names_expected in zip(sections, expected):
        names = re.findall(r"^\| `([^`]+)` \|", section, flags=re.M)
        assert len(names) == len(set(names)) and set(names) == names_expected, set(names) ^ names_expected


def test_parameter_tables_are_well_formed():
    text = (REPO / "docs" / "parameters.md").read_text()
    tables = re.findall(r"((?:^\|.*\|\n)+)", text, flags=re.M)
    assert len(tables) == 4, len(tables)               # robot description, plant, controller, recorder
    for table in tables:
        rows = table.splitlines()
        cells = [len(re.split(r"(?<!\\)\|", row)) for row in rows]
        assert set(cells) == {cells[0]}, [(row[:60], n) for row, n in zip(rows, cells) if n != cells[0]]

