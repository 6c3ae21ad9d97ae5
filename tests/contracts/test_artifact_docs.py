"""The JSON Schemas and the file-format tables are generated from the models, and kept so."""

from __future__ import annotations

from pathlib import Path

from leafprobe.artifacts import BEGIN, END, DOCUMENTED, format_tables, replace_tables, schema_files

ROOT = Path(__file__).resolve().parents[2]
FIX = "run `.venv/bin/python scripts/generate_schemas.py` and commit docs/"


def test_the_json_schemas_in_docs_are_those_of_the_models():
    wanted = schema_files()
    folder = ROOT / "docs" / "schemas"
    on_disk = {p.name: p.read_text(encoding="utf-8") for p in folder.glob("*.schema.json")}
    assert set(on_disk) == set(wanted), f"docs/schemas/ lists other files than the models give; {FIX}"
    stale = [name for name, text in wanted.items() if on_disk[name] != text]
    assert not stale, f"stale JSON Schemas {stale}; {FIX}"
    assert len(wanted) == len(DOCUMENTED)


def test_the_file_format_tables_of_the_architecture_are_those_of_the_models():
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    assert text.count(BEGIN) == 1 and text.count(END) == 1
    assert replace_tables(text) == text, f"the file-format tables of docs/architecture.md are stale; {FIX}"


def test_a_model_change_shows_in_the_tables():
    from leafprobe.artifacts import Leaf

    field = Leaf.model_fields["surface_m"]
    before = field.description
    assert f"| `surface_m` | [x, y, z] \\| null | no | {before} |" in format_tables()
    try:  # a changed model changes the tables, so the test above would fail until they are regenerated
        field.description = "changed"
        assert "| `surface_m` | [x, y, z] \\| null | no | changed |" in format_tables()
    finally:
        field.description = before
