"""Put the verdicts of ``tsfnn check experiments/paper_claims.toml`` into README.md, between its claims markers.

    tsfnn check experiments/paper_claims.toml --out runs/claims --workers 2
    python3 experiments/readme_claims.py runs/claims [--readme README.md]

The README's claims table is ``runs/claims/verdicts.md``'s table, line for line; nothing in it is written by hand.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tsfnn.io import atomic_write_text  # noqa: E402

BEGIN = "<!-- claims: begin (python3 experiments/readme_claims.py runs/claims) -->"
END = "<!-- claims: end -->"


def table_of(verdicts_md: str) -> list[str]:
    """The table lines of a verdicts.md (its header, rule and one row per claim)."""
    rows = [line for line in verdicts_md.splitlines() if line.startswith("|")]
    if len(rows) < 3:
        raise ValueError("no verdicts table in it")
    return rows


def replace_block(readme: str, rows: list[str]) -> str:
    """``readme`` with the lines between :data:`BEGIN` and :data:`END` replaced by ``rows``."""
    if readme.count(BEGIN) != 1 or readme.count(END) != 1 or readme.index(BEGIN) > readme.index(END):
        raise ValueError(f"the README needs one {BEGIN!r} line and one {END!r} line after it")
    head, rest = readme.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return head + BEGIN + "\n" + "\n".join(rows) + "\n" + END + tail


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("check_dir", type=Path, help="the --out folder of tsfnn check (holds verdicts.md)")
    ap.add_argument("--readme", type=Path, default=ROOT / "README.md")
    args = ap.parse_args(argv)
    try:
        rows = table_of((args.check_dir / "verdicts.md").read_text())
        text = replace_block(args.readme.read_text(), rows)
    except (OSError, ValueError) as err:
        print(f"readme_claims: error: {err}", file=sys.stderr)
        return 2
    atomic_write_text(args.readme, text)
    print(f"wrote {len(rows) - 2} claims into {args.readme}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
