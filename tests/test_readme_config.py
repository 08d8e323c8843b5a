"""The README's configuration table names every setting once, with its true default."""

import json
import re

from app.config import Settings
from tests.readme import README

ROW = re.compile(r"^\| `(?P<name>WAITR_[A-Z0-9_]+)` \| (?P<default>[^|]*) \|")


def _table() -> dict[str, str]:
    """variable -> default cell, from the README's Configuration section."""
    text = README.read_text()
    section = text.split("\n## Configuration\n", 1)[1].split("\n## ", 1)[0]
    rows: dict[str, str] = {}
    for line in section.splitlines():
        match = ROW.match(line)
        if match:
            assert match["name"] not in rows, f"{match['name']} is listed twice"
            rows[match["name"]] = match["default"].strip()
    return rows


def _variables() -> dict[str, object]:
    """variable -> default, from Settings."""
    found = {}
    for name, field in Settings.model_fields.items():
        found[field.alias or f"WAITR_{name.upper()}"] = field.default
    return found


def _shown(cell: str, default: object) -> bool:
    """Whether the README's cell states this default."""
    plain = cell.replace("`", "")
    if default is None:
        return plain == "(none)"
    if isinstance(default, bool):
        return plain == str(default).lower()
    if isinstance(default, list):
        return plain == json.dumps(default)
    if isinstance(default, str):
        return plain == (default or "(empty)")
    return float(plain.split()[0].replace(",", "")) == float(default)


def test_every_setting_is_in_the_table_and_nothing_else():
    assert sorted(_table()) == sorted(_variables())


def test_each_default_is_the_one_in_the_code():
    table = _table()
    wrong = {
        name: (table[name], default)
        for name, default in _variables().items()
        if not _shown(table[name], default)
    }
    assert not wrong, f"README default, code default: {wrong}"


def test_the_parser_reads_a_row():
    match = ROW.match("| `WAITR_PORT` | `8000` | its port |")
    assert (match["name"], match["default"]) == ("WAITR_PORT", "`8000`")
    assert _shown("`8589934592`", 8 * 1024**3) and not _shown("(empty)", "x")
