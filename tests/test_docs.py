"""The public API documents itself: every name of ``tsfnn.__all__``, ``tsfnn.batch.__all__`` and
``tsfnn.envs.__all__`` has a docstring (a constant: the string literal after its assignment, the form mkdocstrings
reads), and so has every public method of a public class. The site that renders them is built by .ci/run with
``mkdocs build --strict``."""

from __future__ import annotations

import ast
import importlib
import inspect
import re
import sys
from pathlib import Path

import numpy as np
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
    # (tsfnn re-exports it on first use: a process that had not asked for tsfnn.load_sweep yet reports both names)
    missing = _undocumented()
    assert "tsfnn.batch.load_sweep" in missing and set(missing) <= {"tsfnn.batch.load_sweep", "tsfnn.load_sweep"}


def test_attribute_docstrings_are_read_as_mkdocstrings_reads_them():
    source = 'A = 1\n"""What A is."""\nB = 2\n\nC: int = 3\n"""What C is."""\n'
    assert _attribute_docstring(source, "A") == "What A is."
    assert _attribute_docstring(source, "B") is None
    assert _attribute_docstring(source, "C") == "What C is."


ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_the_readme_is_an_entrance():
    assert len(README.splitlines()) <= 200


def test_the_readmes_test_command_is_what_ci_runs():
    ci = [line for line in (ROOT / ".ci" / "run").read_text().splitlines() if line.startswith("python3 -m venv")]
    assert len(ci) == 1 and ci[0] in README.splitlines()
    assert ci[0].endswith("&& .venv/bin/mkdocs build --strict")


def test_the_readmes_links_lead_to_files_of_the_repository():
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", README)
    missing = [t for t in targets if not t.startswith("http") and not (ROOT / t).exists()]
    assert targets and missing == []


def test_the_readmes_own_controller_runs_as_it_says(tmp_path, monkeypatch):
    # The class of "Validate your own controller" in mine.py, paper.toml's [controller] replaced by its type.
    code = re.search(r"## Validate your own controller.*?```python\n(.*?)```", README, re.S).group(1)
    (tmp_path / "mine.py").write_text(code)
    paper = (ROOT / "experiments" / "paper.toml").read_text()
    head, rest = paper.split("[controller]", 1)
    tail = rest[rest.index("\n[", 1) :] if "\n[" in rest else ""
    (tmp_path / "mine.toml").write_text(head + '[controller]\ntype = "mine:Groundhook"\n' + tail)
    monkeypatch.chdir(tmp_path)
    from tsfnn import load_experiment, simulate

    traj = simulate(load_experiment(tmp_path / "mine.toml", ["sim.duration=0.05"]))
    assert traj.divergence is None and len(traj) == 100
    assert traj["u"][0] == 3000.0 * 0.02  # c_ground dz_u at t = 0: the paper's x0 has dz_u = 0.02 m/s
    assert np.abs(traj["u"]).max() <= 3000.0


def _readme_claims():
    sys.path.insert(0, str(ROOT / "experiments"))
    try:
        import readme_claims
    finally:
        sys.path.pop(0)
    return readme_claims


def test_the_readmes_claims_table_is_the_claims_file_judged():
    # Every claim of experiments/paper_claims.toml, in its order, with its metric: the table readme_claims.py puts
    # between the markers from tsfnn check's verdicts.md (its numbers come from the 248-case run it names).
    from tsfnn.claims import load_claims

    rc = _readme_claims()
    readme = (ROOT / "README.md").read_text()
    block = readme.split(rc.BEGIN)[1].split(rc.END)[0].strip().splitlines()
    rows = [[cell.strip() for cell in line.strip("|").split(" | ")] for line in block[2:]]
    claims = load_claims(ROOT / "experiments" / "paper_claims.toml").claims
    assert [(r[0], r[2]) for r in rows] == [(c.id, c.metric) for c in claims]
    assert all(r[-1] in ("**holds**", "**fails**", "**inconclusive**") for r in rows)


def test_readme_claims_replaces_only_its_block(tmp_path):
    rc = _readme_claims()
    verdicts = "# Verdicts\n\ntext\n\n| id | verdict |\n|---|---|\n| a | **holds** |\n"
    readme = f"top\n{rc.BEGIN}\n| old |\n{rc.END}\nbottom\n"
    assert rc.replace_block(readme, rc.table_of(verdicts)) == (
        f"top\n{rc.BEGIN}\n| id | verdict |\n|---|---|\n| a | **holds** |\n{rc.END}\nbottom\n"
    )
    with pytest.raises(ValueError, match="needs one"):
        rc.replace_block("no markers\n", rc.table_of(verdicts))
    (tmp_path / "check").mkdir()
    (tmp_path / "check" / "verdicts.md").write_text(verdicts)
    (tmp_path / "README.md").write_text(readme)
    assert rc.main([str(tmp_path / "check"), "--readme", str(tmp_path / "README.md")]) == 0
    assert "| a | **holds** |" in (tmp_path / "README.md").read_text()
    assert rc.main([str(tmp_path / "missing"), "--readme", str(tmp_path / "README.md")]) == 2


def test_the_sweep_file_of_batches_md_loads_as_it_says(tmp_path):
    # The annotated sweep file of docs/batches.md, its base the repository's paper.toml: every top-level key it
    # shows is read as one (a key written after [cases.grid] would land in that case's grid).
    from tsfnn import load_sweep

    text = re.search(r"## The sweep file\n\n```toml\n(.*?)```", (ROOT / "docs" / "batches.md").read_text(), re.S)
    (tmp_path / "paper.toml").write_text((ROOT / "experiments" / "paper.toml").read_text())
    (tmp_path / "sweep.toml").write_text(text.group(1))
    sweep = load_sweep(tmp_path / "sweep.toml")
    # passive: 2 fault times x 3 factors; tsfnn: the same x 2 values of k; each x 3 seeds
    assert len(sweep.cases) == (2 * 3 + 2 * 3 * 2) * 3
    assert sweep.name == "fault_factor" and sweep.keep == "trajectories" and sweep.case_timeout_s == 600
