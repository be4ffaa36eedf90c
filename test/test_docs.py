"""The docs travel with the code and stay in step with it.

* docs/parameters.md is exactly what tools/param_tables.py writes from the schemas now, and each
  of its tables has as many cells in every row as in its header (a ``|`` inside a cell is escaped);
* no tracked file sends its reader outside the repository: to the team's shared folder, to the
  restatement of the law that lived there (``control_law.md``, now docs/law.md), or to an issue
  number a clone cannot open.
"""

from __future__ import annotations

import importlib.util
import re
import subprocess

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


def test_results_md_is_what_the_results_give():
    spec = importlib.util.spec_from_file_location("results_tables", REPO / "tools" / "results_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    text = (REPO / "docs" / "results.md").read_text()
    assert module.render(text) == text, "docs/results.md is out of date: run python tools/results_tables.py"


def test_parameter_tables_are_well_formed():
    text = (REPO / "docs" / "parameters.md").read_text()
    tables = re.findall(r"((?:^\|.*\|\n)+)", text, flags=re.M)
    assert len(tables) == 4, len(tables)               # robot description, plant, controller, recorder
    for table in tables:
        rows = table.splitlines()
        cells = [len(re.split(r"(?<!\\)\|", row)) for row in rows]
        assert set(cells) == {cells[0]}, [(row[:60], n) for row, n in zip(rows, cells) if n != cells[0]]


# Files being rewritten on another branch that still carry such references; each leaves this set when
# it is repointed (the test fails while a listed file is already clean, so the set cannot go stale).
PENDING: set[str] = set()

DEAD_END = re.compile(r"shared/(notes|design|paper)|\.\./shared|control_law\.md|issue #\d", re.I)


def test_no_reference_outside_the_repository():
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, text=True)
    files = [f for f in listed.stdout.split("\0") if f]
    if listed.returncode != 0 or not files:
        pytest.skip(f"not a git checkout: {listed.stderr.strip()}")
    hits: dict[str, list[str]] = {}
    for name in files:
        path = REPO / name
        if name == "test/test_docs.py" or not path.is_file() or path.suffix in (".png", ".rrd", ".mcap", ".npz"):
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        for i, line in enumerate(text.splitlines(), 1):
            if DEAD_END.search(line):
                hits.setdefault(name, []).append(f"{i}: {line.strip()[:100]}")
    unexpected = {k: v for k, v in hits.items() if k not in PENDING}
    assert not unexpected, unexpected
    assert not (PENDING - set(hits)), f"clean now, remove from PENDING: {sorted(PENDING - set(hits))}"
