"""The public API documents itself: every name of ``tsfnn.__all__``, ``tsfnn.batch.__all__`` and
``tsfnn.envs.__all__`` has a docstring (a constant: the string literal after its assignment, the form mkdocstrings
reads), and so has every public method of a public class. The site that renders them is built by .ci/run with
``mkdocs build --strict``."""

from __future__ import annotations

import ast
import importlib
import inspect

import pytest

PUBLIC = ["tsfnn", "tsfnn.batch", "tsfnn.envs", "tsfnn.controllers.base"]


def _public_names():
    for module_name in PUBLIC:
        if module_name == "tsfnn.envs":
            pytest.importorskip("gymnasium")
        module = importlib.import_module(module_name)
        for name in module.__all__:
            yield module_name, module, name


def _attribute_docstring(source: str, name: str) -> str | None:
    """The string literal right after ``name = ...`` at the top level of a module's source."""
    body = ast.parse(source).body
    for i, node in enumerate(body):
        targets = (
            [t.id for t in node.targets if isinstance(t, ast.Name)]
            if isinstance(node, ast.Assign)
            else [node.target.id]
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
            else []
        )
        if name in targets and i + 1 < len(body):
            nxt = body[i + 1]
            if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
                return nxt.value.value
    return None


def _constant_docstring(module, name: str) -> str | None:
    """A constant's docstring where it is assigned: in ``module``, or in the module it is imported from there."""
    source = inspect.getsource(module)
    doc = _attribute_docstring(source, name)
    if doc is not None:
        return doc
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and any((a.asname or a.name) == name for a in node.names):
            package = module.__name__ if hasattr(module, "__path__") else module.__name__.rpartition(".")[0]
            home = importlib.import_module("." * node.level + (node.module or ""), package if node.level else None)
            return _constant_docstring(home, name)
    return None


def _own_doc(obj) -> str | None:
    """The object's own docstring: not one inherited from a base class (``tuple``'s, ``object``'s, a Protocol's)."""
    if inspect.isclass(obj):
        return vars(obj).get("__doc__")
    return getattr(obj, "__doc__", None)


def _undocumented() -> list[str]:
    missing = []
    for module_name, module, name in _public_names():
        obj = getattr(module, name)
        if inspect.isclass(obj) or inspect.isfunction(obj) or inspect.ismodule(obj):
            if not (_own_doc(obj) or "").strip():
                missing.append(f"{module_name}.{name}")
            if inspect.isclass(obj):
                for attr, value in vars(obj).items():
                    if attr.startswith("_") or not (inspect.isfunction(value) or isinstance(value, property)):
                        continue
                    if not (value.__doc__ or "").strip():
                        missing.append(f"{module_name}.{name}.{attr}")
        else:  # a constant: documented where it is assigned
            if _constant_docstring(module, name) is None:
                missing.append(f"{module_name}.{name}")
    return missing


def test_every_public_name_has_a_docstring():
    assert _undocumented() == []


def test_the_check_finds_a_missing_docstring(monkeypatch):
    # The check itself: a public function without a docstring is reported by its dotted name.
    import tsfnn.batch

    def load_sweep(path):
        return path

    monkeypatch.setattr(tsfnn.batch, "load_sweep", load_sweep)
    assert _undocumented() == ["tsfnn.batch.load_sweep"]


def test_attribute_docstrings_are_read_as_mkdocstrings_reads_them():
    source = 'A = 1\n"""What A is."""\nB = 2\n\nC: int = 3\n"""What C is."""\n'
    assert _attribute_docstring(source, "A") == "What A is."
    assert _attribute_docstring(source, "B") is None
    assert _attribute_docstring(source, "C") == "What C is."
