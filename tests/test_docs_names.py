"""Every dotted ``bench.`` / ``hydroservo.`` name that README.md and docs/*.md mention
exists: the longest importable module prefix is imported and the rest looked up
as attributes, so a doc cannot send a user to a module or function that is not
there (or no longer is)."""
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: A dotted name not preceded by a word character, a dot, a slash or a hyphen
#: (so ``batch_bench.py``, ``bench/interop/ssp.py`` and ``hydroservo-bench`` are not names).
NAME = re.compile(r"(?<![\w./-])((?:bench|hydroservo)(?:\.[A-Za-z_]\w*)+)")


def _names():
    found = {}
    for doc in DOCS:
        for lineno, line in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
            for name in NAME.findall(line):
                found.setdefault(name, f"{doc.relative_to(ROOT)}:{lineno}")
    return found


NAMES = _names()


def resolve(name: str):
    """The object a dotted name refers to (ImportError / AttributeError if none)."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError as exc:
            if exc.name is not None and not ".".join(parts[:i]).startswith(exc.name):
                raise          # the module exists but imports something missing
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(f"no module {parts[0]}")


def test_the_docs_mention_names_at_all():
    assert len(NAMES) > 20 and "bench.fmi.loop.run_fmus" in NAMES


def test_the_pattern_skips_paths_and_file_names():
    text = "see bench/interop/ssp.py, batch_bench.py and hydroservo-bench; bench.metrics."
    assert NAME.findall(text) == ["bench.metrics"]


@pytest.mark.parametrize("name", sorted(NAMES))
def test_every_dotted_name_in_the_docs_resolves(name):
    try:
        resolve(name)
    except (ImportError, AttributeError) as exc:
        pytest.fail(f"{NAMES[name]}: {name} does not exist ({type(exc).__name__}: {exc})")
