"""The README's Python examples run as written and print what they promise."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


def test_readme_has_api_examples():
    assert len(_python_blocks()) >= 2


def test_readme_examples_run(capsys):
    for block in _python_blocks():
        exec(compile(block, str(README), "exec"), {})
    out = capsys.readouterr().out
    assert re.search(r"front mean abs error: \d+\.\d{3} mm", out)
    assert "Diagnostics(" in out


def test_readme_commands_are_the_ci_commands():
    text = README.read_text(encoding="utf-8")
    ci = (README.parent / ".ci" / "run").read_text(encoding="utf-8")
    assert "pip install . && dtaas compare step" in text
    assert "pip install '.[test]' && pytest" in text and "pip install '.[test]' && pytest" in ci
