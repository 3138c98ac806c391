"""The README's Python API example runs as written."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_readme_python_api_example_runs(capsys):
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1 and 20 <= len(blocks[0].splitlines()) <= 40
    exec(compile(blocks[0], "README.md (Python API)", "exec"), {"__name__": "readme"})
    out = capsys.readouterr().out.splitlines()
    assert "'place': 0" in out[0]                            # the start place, a corridor
    assert out[1].startswith("(") and "explore" in out[1]   # a plan's actions
    status = out[-1].split()[0]
    assert status in ("succeeded", "failed") and out[-1].endswith(" m")
