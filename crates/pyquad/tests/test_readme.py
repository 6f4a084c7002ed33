"""The README's Python example runs as printed."""

import re
from pathlib import Path


def test_readme_python_block_runs():
    readme = Path(__file__).resolve().parents[3] / "README.md"
    blocks = re.findall(r"```python\n(.*?)```", readme.read_text(), re.S)
    assert blocks, "no python block in the README"
    for block in blocks:
        exec(compile(block, "README.md", "exec"), {})
