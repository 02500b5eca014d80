"""docs/device-file.md is generated from SCHEMA and must stay in step with it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from virco.design import schema_doc
from virco.design.device import SCHEMA

PAGE = Path(__file__).resolve().parents[1] / "docs" / "device-file.md"


def test_device_file_page_is_in_sync_with_the_schema():
    assert PAGE.read_text(encoding="utf-8") == schema_doc.markdown(), (
        f"docs/device-file.md differs from SCHEMA in design/device.py; refresh it with "
        f"`{schema_doc.REFRESH}`")


def test_page_lists_every_key_with_unit_and_range():
    text = schema_doc.markdown()
    for f in SCHEMA:
        row = next(line for line in text.splitlines() if line.startswith(f"| `{f.key}` |"))
        assert f"| {f.unit} |" in row
        if not (f.choices or f.pattern):
            assert f"{f.lo:g}" in row or str(int(f.lo)) in row


def test_python_m_entry_writes_the_page(tmp_path):
    out = tmp_path / "page.md"
    r = subprocess.run([sys.executable, "-m", "virco.design.schema_doc", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.read_text(encoding="utf-8") == PAGE.read_text(encoding="utf-8")


def test_the_pages_complete_file_loads_as_the_default_device(tmp_path):
    from virco.design.device import default_device_path, load_device

    text = PAGE.read_text(encoding="utf-8")
    block = text.split("```toml\n", 1)[1].split("```", 1)[0]
    path = tmp_path / "minimal.toml"
    path.write_text(block, encoding="utf-8")
    assert dict(load_device(path).values) == dict(load_device(default_device_path()).values)
