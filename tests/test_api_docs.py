"""docs/API.md: every Python code block runs (in a fresh interpreter, from the checkout)."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "API.md").read_text(), re.S)
pytestmark = pytest.mark.fmu


def test_the_page_has_examples():
    assert len(BLOCKS) >= 6


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_api_md_code_block_runs(index):
    proc = subprocess.run([sys.executable, "-c", BLOCKS[index]], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)
    assert proc.returncode == 0, f"block {index}:\n{BLOCKS[index]}\n{proc.stdout}{proc.stderr}"
    assert proc.stdout.strip(), f"block {index} printed nothing"
