"""The public API's docstrings are true (issue 12, item 6): every public function and
class documents each of its parameters (numpydoc ``Parameters``, as python-control's
docstring test does), and every ``Examples`` section in the package runs."""

from __future__ import annotations

import doctest
import importlib
import inspect
import re
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "piezodob"
PACKAGES = ["piezodob.hysteresis", "piezodob.plants", "piezodob.control", "piezodob.sim",
            "piezodob.experiments", "piezodob.studies", "piezodob.export", "piezodob.report",
            "piezodob.errors"]


def _public() -> list[tuple[str, object]]:
    out = []
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        for name in mod.__all__:
            obj = getattr(mod, name)
            if inspect.isclass(obj) or inspect.isfunction(obj):
                out.append((f"{pkg}.{name}", obj))
    return out


def _documented(doc: str) -> set[str]:
    """Names listed in the numpydoc ``Parameters`` (or, for a record type, ``Attributes``)
    sections (``a, b : type`` lines too)."""
    names: set[str] = set()
    section = r"^(Parameters|Attributes)\n-+\n(.*?)(?=^[A-Z][a-z]+( [A-Z][a-z]+)?\n-+\n|\Z)"
    for m in re.finditer(section, doc, re.S | re.M):
        for line in m.group(2).splitlines():
            head = re.match(r"^(\*{0,2}[A-Za-z_][\w, *]*?)\s*(:|$)", line)
            if head:
                names.update(n.strip().lstrip("*") for n in head.group(1).split(","))
    return names


def _params(obj: object) -> list[str]:
    try:
        sig = inspect.signature(obj)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return []
    return [p.name for p in sig.parameters.values()
            if p.name not in ("self", "cls") and not p.name.startswith("_")
            and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]


@pytest.mark.parametrize(("name", "obj"), _public(), ids=[n for n, _ in _public()])
def test_every_parameter_is_documented(name: str, obj: object) -> None:
    if inspect.isclass(obj) and issubclass(obj, BaseException):
        return  # errors take a message
    params = _params(obj)
    if not params:
        return
    doc = inspect.getdoc(obj) or ""
    missing = [p for p in params if p not in _documented(doc)]
    assert not missing, f"{name}: parameters not in its docstring's Parameters: {missing}"


def _modules_with_examples() -> list[str]:
    mods = []
    for path in sorted(SRC.rglob("*.py")):
        if ">>>" in path.read_text(encoding="utf-8"):
            rel = path.relative_to(SRC.parent).with_suffix("")
            mods.append(".".join(rel.parts).removesuffix(".__init__"))
    return mods


@pytest.mark.parametrize("module", _modules_with_examples())
def test_docstring_examples_run(module: str) -> None:
    mod = importlib.import_module(module)
    res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0 and res.failed == 0, res
