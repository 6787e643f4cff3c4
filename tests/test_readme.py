"""The README's Python example runs as written (so the README never rots)."""

from __future__ import annotations

import os
import re

from conftest import ROOT


def test_readme_python_snippets_run(monkeypatch):
    text = (ROOT / "README.md").read_text()
    snippets = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert snippets, "the README has no python example"
    monkeypatch.chdir(ROOT)
    for code in snippets:
        exec(compile(code, "README.md", "exec"), {"__name__": "readme"})
    assert os.getcwd() == str(ROOT)
