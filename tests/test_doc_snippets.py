"""The Python snippets of the README and the case pages run as written (a user copies them),
each ```python block in a fresh namespace from an empty folder, and print what their
comments say.

A ``print(...)`` line whose comment starts with ``->`` states its output: the numbers before
the first ``:`` of the comment must be the printed numbers, in order, each within half a unit
of its last written digit (``0.69`` means 0.685..0.695), or within a factor of 2 where the
comment writes ``~`` before it (``~1e-15`` means an order of magnitude, for round-off).
"""

import ast
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from fipy_seg.physics.percolation import PercolationWarning

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs" / "cases").glob("*.md"))]
NUMBER = re.compile(r"(~?)(-?\d+(?:\.(\d*))?(?:[eE]([-+]?\d+))?)")


def _snippets():
    for page in PAGES:
        blocks = re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
        for k, code in enumerate(blocks):
            yield pytest.param(code, id=f"{page.relative_to(ROOT)}-{k}")


def _numbers(value) -> list[float]:
    """Every number in a printed value (arrays, tuples, scalars), in order."""
    if isinstance(value, (str, bytes)):
        return [float(m.group(2)) for m in NUMBER.finditer(str(value))]
    if isinstance(value, (tuple, list)):
        return [x for v in value for x in _numbers(v)]
    return [float(x) for x in np.ravel(np.asarray(value, dtype=float))]


def expected(comment: str) -> list[tuple[float, float]]:
    """(value, tolerance) of each number stated in ``-> ...`` before the first colon."""
    text = comment.split("->", 1)[1].split(":", 1)[0]
    out = []
    for m in NUMBER.finditer(text):
        approx, number, decimals, exponent = m.groups()
        value = float(number)
        unit = 10.0 ** (-(len(decimals) if decimals else 0) + int(exponent or 0))
        out.append((value, abs(value) if approx else 0.5 * unit * (1 + 1e-9)))
    return out


def check(line: int, comment: str, *values) -> None:
    got = [x for v in values for x in _numbers(v)]
    want = expected(comment)
    assert len(got) == len(want), f"line {line}: printed {got}, the comment says {comment!r}"
    for g, (w, tol) in zip(got, want):
        assert abs(g - w) <= tol, f"line {line}: printed {g:.6g}, the comment says {comment!r}"


def _instrument(code: str) -> str:
    """``print(a, b)  # -> ...`` becomes ``__check(line, comment, a, b)``."""
    lines = code.split("\n")
    for node in ast.walk(ast.parse(code)):
        if (isinstance(node, ast.Expr) and isinstance(node.value, ast.Call)
                and getattr(node.value.func, "id", None) == "print"):
            text = lines[node.lineno - 1]
            if "# ->" not in text:
                continue
            comment = text.split("#", 1)[1].strip()
            args = ", ".join(ast.get_source_segment(code, a) for a in node.value.args)
            indent = text[: len(text) - len(text.lstrip())]
            lines[node.lineno - 1] = f"{indent}__check({node.lineno}, {comment!r}, {args})"
    return "\n".join(lines)


@pytest.mark.parametrize("code", list(_snippets()))
def test_snippet_runs_and_prints_what_it_says(code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PercolationWarning)   # the log-normal's size ratios
        exec(compile(_instrument(code), "<snippet>", "exec"),
             {"__name__": "__snippet__", "__check": check})


def test_the_stated_values_are_checked():
    """The check above can fail: a wrong digit, a wrong count and a wrong order of magnitude
    are caught; the stated precision is honoured."""
    check(1, "-> 0.69, 1.60: text 3", 0.6912, 1.604)
    with pytest.raises(AssertionError):
        check(1, "-> 0.69, 1.60", 0.6962, 1.604)
    with pytest.raises(AssertionError):
        check(1, "-> (50, 152)", (50, 151))
    with pytest.raises(AssertionError):
        check(1, "-> (50, 152)", (50, 152, 3))
    check(1, "-> ~1e-15: round-off", 1.7e-15)
    with pytest.raises(AssertionError):
        check(1, "-> ~1e-15", 3e-15)


def test_every_snippet_page_states_some_output():
    stated = sum(code.values[0].count("# ->") for code in _snippets())
    assert len(list(_snippets())) >= 6 and stated >= 10
