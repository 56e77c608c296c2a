"""The public API of the library rooms (issue 13): ``__all__``, docstrings, parameters.

Every library module of the experiment, fmi, schemes, verify and interop
rooms (and bench.metrics) declares ``__all__``; every public function and
class it names has a docstring; a public function that takes parameters
documents them in a numpydoc "Parameters" section (a class: in its own or
its ``__init__``'s docstring), naming each one; public methods of public
classes have a docstring; public functions have type hints on their return.
"""
import dataclasses
import importlib
import inspect
import re

import pytest

MODULES = [
    "bench.experiment", "bench.fmi", "bench.schemes", "bench.verify", "bench.interop",
    "bench.experiment.experiment", "bench.experiment.slots", "bench.experiment.scenarios",

    "bench.fmi.unit", "bench.fmi.loop", "bench.fmi.freshness", "bench.fmi.contract",
    "bench.experiment.options",
    "bench.schemes.drivers", "bench.schemes.core", "bench.schemes.fmu", "bench.schemes.me",
    "bench.schemes.radau",
    "bench.verify.reference", "bench.verify.tube", "bench.verify.check",
    "bench.interop.ssp", "bench.interop.cosim", "bench.interop.me_loop",
    "bench.interop.omsimulator", "bench.interop.tools",
    "bench.metrics",
]

_SECTION = re.compile(r"^\s*Parameters\s*\n\s*-{5,}\s*$", re.M)


def _public(mod):
    for name in mod.__all__:
        obj = getattr(mod, name)
        if (inspect.isfunction(obj) or inspect.isclass(obj)) and \
                getattr(obj, "__module__", None) == mod.__name__:
            yield name, obj


def _params(fn):
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return []
    return [p for p in sig.parameters.values()
            if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]


def _documented(doc, names):
    """Names missing from the doc's Parameters section (numpydoc: ``a, b : type``)."""
    m = _SECTION.search(doc or "")
    if not m:
        return names
    body = doc[m.end():]
    end = re.search(r"^\s*(Returns|Raises|Yields|Notes|Examples|See Also)\s*\n\s*-{3,}", body, re.M)
    body = body[:end.start()] if end else body
    listed = set()
    for line in body.splitlines():
        head = line.split(":")[0]
        for part in head.split(","):
            listed.add(part.strip())
    return [n for n in names if n not in listed]


@pytest.mark.parametrize("name", MODULES)
def test_module_declares_all_and_documents_its_api(name):
    mod = importlib.import_module(name)
    assert mod.__doc__ and mod.__doc__.strip(), f"{name}: no module docstring"
    assert hasattr(mod, "__all__"), f"{name}: no __all__"
    missing = [n for n in mod.__all__ if not hasattr(mod, n)]
    assert not missing, f"{name}.__all__ names what it does not define: {missing}"
    problems = []
    for attr, obj in _public(mod):
        doc = inspect.getdoc(obj)
        if not doc:
            problems.append(f"{attr}: no docstring")
            continue
        if inspect.isfunction(obj):
            params = [p.name for p in _params(obj)]
            if params:
                absent = _documented(obj.__doc__, params)
                if absent:
                    problems.append(f"{attr}: Parameters section lacks {absent}")
            if inspect.signature(obj).return_annotation is inspect.Signature.empty \
                    and not attr.startswith("__"):
                problems.append(f"{attr}: no return type hint")
        else:
            init = obj.__dict__.get("__init__")
            params = [p.name for p in _params(init)] if inspect.isfunction(init) else []
            if dataclasses.is_dataclass(obj) or issubclass(obj, tuple):
                params = []  # generated __init__: the fields are documented where declared
            if params:
                absent = _documented((obj.__doc__ or "") + "\n" + (init.__doc__ or ""), params)
                if absent:
                    problems.append(f"{attr}: Parameters section lacks {absent}")
            for mname, meth in vars(obj).items():
                if mname.startswith("_") or not inspect.isfunction(meth):
                    continue
                if not inspect.getdoc(meth):
                    problems.append(f"{attr}.{mname}: no docstring")
    assert not problems, f"{name}:\n  " + "\n  ".join(problems)


def test_the_checker_finds_an_undocumented_parameter():
    """The Parameters check itself: a missing name is reported, a listed one is not."""
    doc = "Do it.\n\nParameters\n----------\na, b : float\n    Numbers.\n"
    assert _documented(doc, ["a", "b"]) == []
    assert _documented(doc, ["a", "c"]) == ["c"]
    assert _documented("Do it.", ["a"]) == ["a"]
