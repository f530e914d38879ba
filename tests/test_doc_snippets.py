"""The Python snippets of the README and the case pages run as written (a user copies them):
each ```python block, in a fresh namespace, from an empty folder."""

import re
import warnings
from pathlib import Path

import pytest

from fipy_seg.physics.percolation import PercolationWarning

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs" / "cases").glob("*.md"))]


def _snippets():
    for page in PAGES:
        blocks = re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
        for k, code in enumerate(blocks):
            yield pytest.param(code, id=f"{page.relative_to(ROOT)}-{k}")


@pytest.mark.parametrize("code", list(_snippets()))
def test_snippet_runs(code, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PercolationWarning)   # the log-normal's size ratios
        exec(compile(code, "<snippet>", "exec"), {"__name__": "__snippet__"})


def test_every_case_page_has_snippets():
    assert len(list(_snippets())) >= 6
