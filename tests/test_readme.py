"""The README's Python example runs as written and prints what docs/claims.md reports.

The code blocks of the README's "From Python" section are executed in order in one namespace
(a user pasting them); the names the text mentions as ``hl.<name>`` must be exported.
"""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest

import hydrolift as hl

README = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")


def _section(title: str) -> str:
    start = README.index(f"## {title}")
    end = README.find("\n## ", start + 1)
    return README[start:] if end < 0 else README[start:end]


def test_names_the_readme_uses_are_exported():
    names = set(re.findall(r"\bhl\.([A-Za-z_]\w*)", README))
    assert names, "the README shows no hl.<name>"
    missing = sorted(n for n in names if not hasattr(hl, n))
    assert not missing, missing
    assert all(n in hl.__all__ for n in names)


def test_python_example_runs_and_prints_the_case1_adrac_figures():
    blocks = re.findall(r"```python\n(.*?)```", _section("From Python"), flags=re.S)
    assert blocks
    namespace: dict = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        for code in blocks:
            exec(compile(code, "README.md", "exec"), namespace)
    first = out.getvalue().split("\n")[0].split()
    # Case 1, ADRAC: status ok, max |e| 0.003114 deg, RMS 0.0002282 deg (docs/claims.md); the
    # closed loop amplifies round-off, so the statistics are compared to 1e-3 relative
    assert first[0] == "ok"
    assert float(first[1]) == pytest.approx(0.003114, rel=1e-3)
    assert float(first[2]) == pytest.approx(0.0002282, rel=1e-3)
    assert namespace["theta_hat"].shape == (80000, 6)
