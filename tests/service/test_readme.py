"""The README's settings table and the Settings class say the same thing."""

from __future__ import annotations

import re
from pathlib import Path

from service.settings import Settings

README = Path(__file__).resolve().parents[2] / "README.md"


def test_every_setting_is_in_the_readme_table_and_nothing_else() -> None:
    text = README.read_text()
    table = set(re.findall(r"^\| `CELLPLACE_([A-Z_]+)` \|", text, flags=re.M))
    assert table == {name.upper() for name in Settings.model_fields}


def test_the_first_command_runs_the_service_demo() -> None:
    text = README.read_text()
    assert "python3 -m pip install -c requirements.lock -e . && cellplace demo" in text
    assert (
        "python3 -m pip install -c requirements.lock -e '.[test]' && python3 -m pytest -q" in text
    )


def test_ci_runs_the_readme_test_command_and_the_checks() -> None:
    ci = (README.parent / ".ci" / "run").read_text()
    assert "python3 -m pip install -c requirements.lock -e '.[test]' && python3 -m pytest -q" in ci
    for check in (".ci/lock --check", "ruff check", "ruff format --check", "mypy"):
        assert check in ci, check
