"""The generated firmware checked in under firmware_c/ is what the toolchain generates now.

Refresh after an intended change with the command in the failure message, or all at once with
``python -m pytest tests/test_golden.py --update-golden``.
"""

from __future__ import annotations

import difflib
import shutil

import pytest

from virco.codegen.generate import render, write_folder
from virco.codegen.golden import GOLDEN
from virco.outputs import RECORD, check_folder


@pytest.mark.slow
@pytest.mark.parametrize("golden", GOLDEN, ids=lambda g: g.folder)
def test_checked_in_firmware_is_fresh(golden, default_device, update_golden):
    fresh = render(default_device, golden.config,
                   command=golden.command.replace(f"firmware_c/{golden.folder}", "DIR"))
    if update_golden:
        # These folders are under version control, and a merge may have changed their files
        # after virco's record of them was written: git, not the record, keeps what they were.
        shutil.rmtree(golden.path, ignore_errors=True)
        write_folder(fresh, golden.path)
    on_disk = {p.name for p in golden.path.iterdir()} if golden.path.is_dir() else set()
    problems = []
    if on_disk != set(fresh.files) | {RECORD}:
        problems.append(f"files on disk {sorted(on_disk)} != generated "
                        f"{sorted(fresh.files)} and {RECORD}")
    else:
        check_folder(golden.path)  # the refresh command in the message below can replace it
    for name, text in fresh.files.items():
        path = golden.path / name
        old = path.read_text() if path.is_file() else ""
        if old != text:
            diff = difflib.unified_diff(old.splitlines(), text.splitlines(),
                                        f"checked-in {path.name}", f"generated {name}",
                                        lineterm="", n=2)
            problems.append("\n".join(list(diff)[:60]))
    if problems:
        pytest.fail(f"firmware_c/{golden.folder} is stale. Refresh it with\n"
                    f"    {golden.command}\n"
                    f"(or python -m pytest tests/test_golden.py --update-golden)\n\n"
                    + "\n\n".join(problems), pytrace=False)
