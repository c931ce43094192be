"""The public API: tsfnn.__all__ and every example of docs/api.md, run as it stands."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

import tsfnn

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), re.S)


def test_all_names_what_a_script_needs_and_each_resolves():
    for name in ("load_experiment", "simulate", "compute_metrics", "write_run", "record", "Controller"):
        assert name in tsfnn.__all__
    for name in tsfnn.__all__:
        assert getattr(tsfnn, name) is not None
    with pytest.raises(AttributeError):
        tsfnn.no_such_name  # noqa: B018


def test_import_tsfnn_does_not_load_mujoco():
    code = "import sys, tsfnn; print('mujoco' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip() == "False"


@pytest.mark.parametrize("block", BLOCKS, ids=[b.splitlines()[-1][:40] for b in BLOCKS])
def test_every_example_of_docs_api_md_runs_and_prints_what_it_says(block):
    r = subprocess.run([sys.executable, "-c", block], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    for expected in re.findall(r"^ *print\(.*\)  # (.+?)(?:;.*)?$", block, re.M):
        assert expected in r.stdout, (expected, r.stdout)
