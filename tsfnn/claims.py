"""Claims as data: a claims file names a sweep and the claims to judge on its cases, each by a paired statistic.

A claims file (TOML; the whole format with an example is in docs/claims.md)::

    sweep = "compare_seeds.toml"      # the cases (relative to this file); or an inline [sweep] table
    confidence = 0.95                 # optional, the default

    [[claim]]
    id = "comfort-vs-passive"         # unique, [A-Za-z0-9_-]+
    text = "The T-S FNN rides better than the passive suspension (Conclusions)"
    metric = "ddzs_wk_rms_mps2"       # a results metric column
    subject = { label = "tsfnn" }     # the rows whose every key matches
    against = { label = "passive" }   # the rows paired with the subject's, or a number (in the metric's unit)
    where = { faults = [] }           # optional: both sides restricted to these rows
    relation = "<"                    # "<", "<=", ">", ">=", or "within" (with tolerance)
    margin = 0.0                      # optional, relative: "<" means subject < (1 - margin) * against
    # tolerance = 0.05                # "within": abs(subject / against - 1) <= tolerance
    # pair_on = ["road.seed"]         # optional: the columns a pair shares (default: below)
    # failed = "inconclusive"         # or "fails" (a subject that failed counts against it) or "ignore"

**Pairing.** A subject row and an ``against`` row form a pair when they are equal on ``pair_on``, or, without it,
on every override column of the sweep except ``name``, ``label``, the ``controller`` columns and the columns named
in ``subject`` and ``against``: a seed pairs with the same seed, a fault with the same fault, whatever the two
controllers' parameters. A subject row without exactly one partner is an error naming the claim and the row. A
selector key is a column (``label``, ``controller.type``, an override column) or a path into one
(``faults.0.K_a_factor`` into the ``faults`` column).

**The statistic.** For each pair i, r_i = subject_i / against_i (against a number: the number). The statistic is
the mean of r_i with a bootstrap confidence interval at ``confidence`` (:func:`scipy.stats.bootstrap`, BCa,
:data:`N_RESAMPLES` resamples, the fixed seed :data:`SEED`, so that a verdict is deterministic); fewer than 2
pairs have no interval. The threshold is 1 - margin for "<" and "<=", 1 + margin for ">" and ">=", and
[1 - tolerance, 1 + tolerance] for "within".

**The verdict.** ``holds`` when the whole interval is on the claimed side of the threshold, ``fails`` when it is
wholly on the other side, ``inconclusive`` otherwise; one pair: ``holds`` or ``fails`` by its value. A pair whose
case failed (diverged, raised, did not finish) or whose metric is undefined is left out and named; with a left-out
pair the verdict is at most ``inconclusive``, unless ``failed = "fails"`` (a subject case that failed makes the
claim fail; a pair whose ``against`` case alone failed is left out as by default) or ``failed = "ignore"`` (the
verdict of the other pairs). Also reported: the share of pairs on the claimed side (the probability of
improvement), and min and max r_i.

An ``against`` value must be > 0 and finite: the ratio of a zero is no number, and a negative one turns the
relation around; such a pair is an error naming the claim and the row.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from . import markdown
from .configtools import ConfigError, read_toml, unknown_key
from .input_files import CLAIMS_KEYS

__all__ = [
    "Claim",
    "ClaimsFile",
    "Pair",
    "Verdict",
    "load_claims",
    "claims_from_mapping",
    "case_rows",
    "pair_rows",
    "judge",
    "paired_ratio",
    "ratio_statistic",
    "verdicts_markdown",
    "N_RESAMPLES",
    "SEED",
]

#: Bootstrap resamples of every claim's interval, and the seed of their generator (a verdict is deterministic).
N_RESAMPLES = 10_000
SEED = 20_24

RELATIONS = ("<", "<=", ">", ">=", "within")
FAILED = ("inconclusive", "fails", "ignore")
_CLAIM_KEYS = (
    "id",
    "text",
    "metric",
    "subject",
    "against",
    "where",
    "relation",
    "margin",
    "tolerance",
    "pair_on",
    "failed",
)
_ID = re.compile(r"[A-Za-z0-9_-]+")
#: Columns never compared to pair rows: what names a case and what sets its controller.
_NOT_PAIRED = ("case_id", "status", "error", "wall_s", "name", "label", "controller")
_ABSENT = object()  # a selector path that a row does not have


@dataclass(frozen=True)
class Claim:
    """One ``[[claim]]`` table, checked. ``against`` is a selector (dict) or a number in the metric's unit."""

    id: str
    text: str
    metric: str
    subject: dict[str, Any]
    against: dict[str, Any] | float
    relation: str
    where: dict[str, Any] = field(default_factory=dict)
    margin: float = 0.0
    tolerance: float | None = None
    pair_on: tuple[str, ...] | None = None
    failed: str = "inconclusive"

    @property
    def threshold(self) -> float | tuple[float, float]:
        """Of the mean ratio: 1 - margin ("<", "<="), 1 + margin (">", ">="), (1 - tol, 1 + tol) ("within")."""
        if self.relation == "within":
            return (1.0 - self.tolerance, 1.0 + self.tolerance)
        return 1.0 - self.margin if self.relation in ("<", "<=") else 1.0 + self.margin

    def on_claimed_side(self, r: float) -> bool:
        """Whether one ratio r is on the side of the threshold that the claim says."""
        thr = self.threshold
        return {
            "<": lambda: r < thr,
            "<=": lambda: r <= thr,
            ">": lambda: r > thr,
            ">=": lambda: r >= thr,
            "within": lambda: thr[0] <= r <= thr[1],
        }[self.relation]()

    def relation_text(self) -> str:
        """``< 0.9``, ``within [0.95, 1.05]``: the relation of the ratio to its threshold."""
        thr = self.threshold
        if self.relation == "within":
            return f"within [{thr[0]:.4g}, {thr[1]:.4g}]"
        return f"{self.relation} {thr:.4g}"


@dataclass(frozen=True)
class ClaimsFile:
    """A claims file, read: its sweep (:class:`tsfnn.batch.Sweep`, every case resolved), confidence, claims."""

    path: Path | None
    sweep: Any
    confidence: float
    claims: tuple[Claim, ...]


@dataclass(frozen=True)
class Pair:
    """A subject row and its partner (None against a number), their metric values and r = subject / against."""

    subject: str  # the row, described (:func:`describe_row`)
    against: str | None
    subject_value: float | None
    against_value: float | None
    ratio: float | None  # None when the pair is left out
    left_out: str | None = None  # why: "subject diverged", ...
    key: str = ""  # the values the two rows share (the pairing columns'), for a plot's axis


@dataclass(frozen=True)
class Verdict:
    """A claim judged: the pairs, the statistic of their ratios, the verdict."""

    claim: Claim
    confidence: float
    pairs: tuple[Pair, ...]
    verdict: str  # "holds" | "fails" | "inconclusive"
    mean_ratio: float | None
    ci_low: float | None
    ci_high: float | None
    share: float | None  # of the pairs used: the fraction on the claimed side
    min_ratio: float | None
    max_ratio: float | None

    @property
    def used(self) -> tuple[Pair, ...]:
        return tuple(p for p in self.pairs if p.left_out is None)

    @property
    def left_out(self) -> tuple[Pair, ...]:
        return tuple(p for p in self.pairs if p.left_out is not None)

    def as_dict(self) -> dict[str, Any]:
        c = self.claim
        thr = c.threshold
        return {
            "id": c.id,
            "text": c.text,
            "metric": c.metric,
            "subject": c.subject,
            "against": c.against,
            "where": c.where,
            "relation": c.relation,
            "margin": c.margin,
            "tolerance": c.tolerance,
            "threshold": list(thr) if isinstance(thr, tuple) else thr,
            "failed": c.failed,
            "confidence": self.confidence,
            "pairs": len(self.used),
            "left_out": [{"subject": p.subject, "against": p.against, "reason": p.left_out} for p in self.left_out],
            "mean_ratio": self.mean_ratio,
            "ci_low": self.ci_low,
            "ci_high": self.ci_high,
            "share": self.share,
            "min_ratio": self.min_ratio,
            "max_ratio": self.max_ratio,
            "verdict": self.verdict,
            "pair": [dataclasses.asdict(p) for p in self.pairs],
        }


# ------------------------------------------------------------------------------------------------ the file


def load_claims(path: str | Path) -> ClaimsFile:
    """Read and check a claims file and its sweep; the pairing of every claim is checked on the sweep's cases.
    Raises ConfigError (one line naming the key) for anything wrong."""
    path = Path(path)
    return claims_from_mapping(read_toml(path), path.resolve().parent, path=path)


def claims_from_mapping(data: dict[str, Any], base_dir: Path, *, path: Path | None = None) -> ClaimsFile:
    """A parsed claims file, checked; ``sweep`` is read relative to ``base_dir``. Raises ConfigError."""
    from .batch import load_sweep, sweep_from_mapping

    if not isinstance(data, dict):
        raise ConfigError("", "a claims file must be a table")
    for key in data:
        if key not in CLAIMS_KEYS:
            from .config import wrong_file_hint

            raise unknown_key(key, CLAIMS_KEYS, "claims-file key", wrong_file_hint(data, "claims"))
    sweep_spec = data.get("sweep")
    if isinstance(sweep_spec, str):
        try:
            sweep = load_sweep(base_dir / sweep_spec)
        except ConfigError as err:
            raise ConfigError(err.key or "sweep", f"{err.reason} (in the sweep {sweep_spec})") from None
    elif isinstance(sweep_spec, dict):
        try:
            sweep = sweep_from_mapping(sweep_spec, base_dir, path=path)
        except ConfigError as err:
            raise err.under("sweep") from None
    elif sweep_spec is None:
        raise ConfigError("sweep", "missing: a sweep file (relative to the claims file) or an inline [sweep] table")
    else:
        raise ConfigError("sweep", f"must be a path string or a table, got {sweep_spec!r}")
    confidence = data.get("confidence", 0.95)
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not 0 < confidence < 1:
        raise ConfigError("confidence", f"must be a number between 0 and 1 (exclusive), got {confidence!r}")
    tables = data.get("claim")
    if tables is None:
        raise ConfigError("claim", "missing: at least one [[claim]] table")
    if not isinstance(tables, list) or not tables or not all(isinstance(t, dict) for t in tables):
        raise ConfigError("claim", "must be one or more [[claim]] tables")
    claims: list[Claim] = []
    for i, table in enumerate(tables):
        claim = _claim(table, i)
        if any(c.id == claim.id for c in claims):
            raise ConfigError(f"claim.{i}.id", f"{claim.id!r} is the id of an earlier claim; ids must be unique")
        claims.append(claim)
    out = ClaimsFile(path, sweep, float(confidence), tuple(claims))
    rows = case_rows(sweep)
    for claim in out.claims:  # a pairing that cannot work is known before anything runs
        pair_rows(claim, rows, sweep.override_keys)
    return out


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _claim(t: dict[str, Any], i: int) -> Claim:
    cid = t.get("id")
    if not isinstance(cid, str) or not _ID.fullmatch(cid):
        raise ConfigError(f"claim.{i}.id", f"must be a string of letters, digits, _ and -, got {cid!r}")
    key = f"claim.{cid}"
    for k in t:
        if k not in _CLAIM_KEYS:
            raise unknown_key(f"{key}.{k}", _CLAIM_KEYS, "claim key")
    for k in ("text", "metric"):
        if not isinstance(t.get(k), str) or not t[k].strip():
            raise ConfigError(f"{key}.{k}", f"must be a non-empty string, got {t.get(k)!r}")
    subject = t.get("subject")
    if not isinstance(subject, dict) or not subject:
        raise ConfigError(f"{key}.subject", f"must be a table of column = value, got {subject!r}")
    against = t.get("against")
    if _number(against):
        if not (math.isfinite(against) and against > 0):
            raise ConfigError(f"{key}.against", f"a number must be finite and > 0, got {against!r}")
        against = float(against)
    elif not isinstance(against, dict) or not against:
        raise ConfigError(f"{key}.against", f"must be a table of column = value or a number, got {against!r}")
    where = t.get("where", {})
    if not isinstance(where, dict):
        raise ConfigError(f"{key}.where", f"must be a table of column = value, got {where!r}")
    relation = t.get("relation")
    if relation not in RELATIONS:
        raise ConfigError(f"{key}.relation", f"must be one of {', '.join(RELATIONS)}, got {relation!r}")
    margin = t.get("margin", 0.0)
    if not _number(margin) or not math.isfinite(margin) or margin < 0:
        raise ConfigError(f"{key}.margin", f"must be a number >= 0, got {margin!r}")
    if relation in ("<", "<=") and margin >= 1:
        raise ConfigError(f"{key}.margin", f"must be < 1 with {relation!r} (the threshold is 1 - margin), got {margin}")
    tolerance = t.get("tolerance")
    if relation == "within":
        if tolerance is None:
            raise ConfigError(f"{key}.tolerance", 'missing: "within" needs a tolerance (abs(ratio - 1) <= tolerance)')
        if not _number(tolerance) or not math.isfinite(tolerance) or tolerance <= 0:
            raise ConfigError(f"{key}.tolerance", f"must be a number > 0, got {tolerance!r}")
        if "margin" in t:
            raise ConfigError(f"{key}.margin", '"within" has a tolerance, not a margin')
        tolerance = float(tolerance)
    elif tolerance is not None:
        raise ConfigError(f"{key}.tolerance", f'only "within" has a tolerance; relation is {relation!r} (use margin)')
    pair_on = t.get("pair_on")
    if pair_on is not None:
        if not isinstance(pair_on, list) or not all(isinstance(k, str) and k for k in pair_on):
            raise ConfigError(f"{key}.pair_on", f"must be a list of column names, got {pair_on!r}")
        if isinstance(against, float):
            raise ConfigError(f"{key}.pair_on", "against a number there is nothing to pair with")
        pair_on = tuple(pair_on)
    failed = t.get("failed", "inconclusive")
    if failed not in FAILED:
        raise ConfigError(f"{key}.failed", f"must be one of {', '.join(FAILED)}, got {failed!r}")
    return Claim(
        id=cid,
        text=t["text"],
        metric=t["metric"],
        subject=dict(subject),
        against=against if isinstance(against, float) else dict(against),
        relation=relation,
        where=dict(where),
        margin=float(margin),
        tolerance=tolerance,
        pair_on=pair_on,
        failed=failed,
    )


# ------------------------------------------------------------------------------------------------ the rows


def case_rows(sweep) -> list[dict[str, Any]]:
    """One row per case of ``sweep`` as the results table will have it, without metrics: what pairing needs."""
    from .batch.results import _row

    return [_row(c, {"status": "ok"}, sweep.override_keys) for c in sweep.cases]


def _decode(value: Any) -> Any:
    from .batch import decode_cell

    return decode_cell(value)


def _resolve(row: dict[str, Any], key: str) -> Any:
    """The value of a selector key in a row: its column, or a path into one (``faults.0.K_a_factor``)."""
    if key in row:
        return _decode(row[key])
    parts = key.split(".")
    for n in range(len(parts) - 1, 0, -1):
        head = ".".join(parts[:n])
        if head in row:
            value = _decode(row[head])
            for p in parts[n:]:
                if isinstance(value, list) and p.isdigit() and int(p) < len(value):
                    value = value[int(p)]
                elif isinstance(value, dict) and p in value:
                    value = value[p]
                else:
                    return _ABSENT
            return value
    return _ABSENT


def _known(key: str, columns: Iterable[str]) -> bool:
    columns = set(columns)
    parts = key.split(".")
    return any(".".join(parts[:n]) in columns for n in range(len(parts), 0, -1))


def _same(a: Any, b: Any) -> bool:
    """Equal as configuration values: 1 == 1.0, tables and arrays item by item, a bool only equal to a bool."""
    if isinstance(a, bool) or isinstance(b, bool):
        return isinstance(a, bool) and isinstance(b, bool) and a == b
    if _number(a) and _number(b):
        return float(a) == float(b)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def _matches(row: dict[str, Any], selector: dict[str, Any]) -> bool:
    return all((v := _resolve(row, k)) is not _ABSENT and _same(v, want) for k, want in selector.items())


def _canonical(value: Any) -> str:
    """A hashable text of a value, equal for equal values (1 and 1.0 alike)."""

    def norm(v):
        if isinstance(v, bool) or v is None or isinstance(v, str):
            return v
        if _number(v):
            return float(v)
        if isinstance(v, dict):
            return {k: norm(x) for k, x in sorted(v.items())}
        if isinstance(v, (list, tuple)):
            return [norm(x) for x in v]
        return str(v)

    return "<absent>" if value is _ABSENT else json.dumps(norm(value), sort_keys=True)


def describe_row(row: dict[str, Any], keys: Sequence[str] = ()) -> str:
    """``iso_tsfnn (road.seed = 3, faults = []) [case 1a2b...]``: a row by its label, its pairing values, its id."""
    parts = []
    for k in keys:
        v = _resolve(row, k)
        if v is not _ABSENT and v is not None:
            text = v if isinstance(v, str) else _compact(v)
            parts.append(f"{k} = {text}")
    label = row.get("name") or row.get("label") or "?"
    inner = f" ({', '.join(parts)})" if parts else ""
    return f"{label}{inner} [case {row.get('case_id')}]"


def _selector_text(selector: dict[str, Any]) -> str:
    """``skyhook`` for ``{label = "skyhook"}``, else ``key = value, ...``."""
    if list(selector) == ["label"] and isinstance(selector["label"], str):
        return selector["label"]
    return ", ".join(f"{k} = {v if isinstance(v, str) else _compact(v)}" for k, v in selector.items())


def _key_text(row: dict[str, Any], keys: Sequence[str]) -> str:
    """The row's values of the pairing columns that vary, short: ``seed 3, faults []``."""
    parts = []
    for k in keys:
        v = _resolve(row, k)
        if v is not _ABSENT and v is not None:
            parts.append(f"{k.rsplit('.', 1)[-1]} {v if isinstance(v, str) else _compact(v)}")
    return ", ".join(parts)


def _compact(v: Any) -> str:
    from .config import toml_value

    try:
        return toml_value(v)
    except (TypeError, ValueError):
        return json.dumps(v)


def pair_keys(claim: Claim, override_keys: Sequence[str]) -> tuple[str, ...]:
    """The columns a pair shares: ``pair_on``, else every override column but the names, the controller's and
    the columns that ``subject`` and ``against`` name."""
    if claim.pair_on is not None:
        return claim.pair_on
    named = {k.split(".")[0] if k.split(".")[0] in override_keys else k for k in claim.subject}
    named |= set(claim.subject)
    if isinstance(claim.against, dict):
        named |= set(claim.against) | {k.split(".")[0] for k in claim.against}
    return tuple(
        k
        for k in override_keys
        if k not in _NOT_PAIRED and not k.startswith("controller.") and k not in named and k.split(".")[0] not in named
    )


def pair_rows(
    claim: Claim, rows: list[dict[str, Any]], override_keys: Sequence[str]
) -> list[tuple[dict[str, Any], dict[str, Any] | None]]:
    """The claim's (subject row, against row) pairs (against row None against a number). Raises ConfigError when
    a selector names no column, selects no row, or a subject row has no or several partners."""
    key = f"claim.{claim.id}"
    columns = set().union(*(r.keys() for r in rows)) if rows else set()
    selectors = [("where", claim.where), ("subject", claim.subject)]
    if isinstance(claim.against, dict):
        selectors.append(("against", claim.against))
    for name, sel in selectors:
        for k in sel:
            if not _known(k, columns):
                cols = sorted(c for c in columns if not c.startswith("metric:") and c not in ("error", "wall_s"))
                raise unknown_key(f"{key}.{name}.{k}", cols, "column")
    pkeys = pair_keys(claim, override_keys)
    for k in pkeys:
        if not _known(k, columns):
            raise ConfigError(f"{key}.pair_on", f"{k!r} is not a column of the results")
    pool = [r for r in rows if _matches(r, claim.where)]
    subjects = [r for r in pool if _matches(r, claim.subject)]
    if not subjects:
        raise ConfigError(f"{key}.subject", f"no case matches {_compact(claim.subject)}{_where(claim)}{_labels(rows)}")
    if not isinstance(claim.against, dict):
        return [(r, None) for r in subjects]
    against = [r for r in pool if _matches(r, claim.against)]
    if not against:
        raise ConfigError(f"{key}.against", f"no case matches {_compact(claim.against)}{_where(claim)}{_labels(rows)}")
    both = {id(r) for r in subjects} & {id(r) for r in against}
    if both:
        row = next(r for r in subjects if id(r) in both)
        raise ConfigError(f"{key}.against", f"selects a subject row too: {describe_row(row, pkeys)}")
    by_key: dict[tuple, list[dict]] = {}
    for r in against:
        by_key.setdefault(tuple(_canonical(_resolve(r, k)) for k in pkeys), []).append(r)
    pairs = []
    named_by = _telling(subjects, [k for k in override_keys if k not in _NOT_PAIRED])
    for r in subjects:
        partners = by_key.get(tuple(_canonical(_resolve(r, k)) for k in pkeys), [])
        if len(partners) != 1:
            what = "no partner" if not partners else f"{len(partners)} partners"
            on = f"equal on {', '.join(pkeys)}" if pkeys else "(no column to pair on)"
            raise ConfigError(
                key,
                f"the subject row {describe_row(r, named_by)} has {what} among the against rows {on}; "
                "narrow them with where or name the columns with pair_on",
            )
        pairs.append((r, partners[0]))
    return pairs


def _telling(rows: list[dict[str, Any]], keys: Sequence[str]) -> list[str]:
    """The keys whose values differ among ``rows``: what tells one row from another."""
    return [k for k in keys if len({_canonical(_resolve(r, k)) for r in rows}) > 1]


def _where(claim: Claim) -> str:
    return f" where {_compact(claim.where)}" if claim.where else ""


def _labels(rows: list[dict[str, Any]]) -> str:
    labels = sorted({str(r.get("label")) for r in rows})
    return f"; labels: {', '.join(labels)}" if labels else ""


# ------------------------------------------------------------------------------------------------ the statistic


def ratio_statistic(
    ratios: Sequence[float], confidence: float = 0.95, *, n_resamples: int = N_RESAMPLES, seed: int = SEED
) -> tuple[float, float | None, float | None]:
    """(mean, low, high) of the ratios r_i: the mean and its BCa bootstrap interval at ``confidence``
    (:func:`scipy.stats.bootstrap`, ``n_resamples`` resamples from ``numpy.random.default_rng(seed)``). Fewer than
    2 ratios: no interval (None, None). Ratios all equal: the interval is that value (the bootstrap distribution is
    one point; BCa's acceleration is 0/0 there)."""
    r = np.asarray(ratios, dtype=float)  # (n_pairs,)
    if r.size == 0:
        raise ValueError("no ratios")
    mean = float(r.mean())
    if r.size < 2:
        return mean, None, None
    if np.ptp(r) == 0:
        return mean, mean, mean
    from scipy.stats import bootstrap

    with warnings.catch_warnings():  # BCa on a few distinct values warns of degeneracy; it is handled below
        warnings.simplefilter("ignore")
        res = bootstrap(
            (r,),
            np.mean,
            confidence_level=confidence,
            n_resamples=n_resamples,
            method="BCa",
            vectorized=True,
            rng=np.random.default_rng(seed),
        )
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (math.isfinite(lo) and math.isfinite(hi)):  # BCa undefined (e.g. two distinct values): percentile
        boot = res.bootstrap_distribution
        alpha = (1 - confidence) / 2
        lo, hi = float(np.quantile(boot, alpha)), float(np.quantile(boot, 1 - alpha))
    return mean, lo, hi


def _interval_verdict(claim: Claim, lo: float, hi: float) -> str:
    """holds: the whole interval [lo, hi] on the claimed side; fails: wholly on the other; else inconclusive."""
    if claim.on_claimed_side(lo) and claim.on_claimed_side(hi):  # the claimed side is an interval: ends suffice
        return "holds"
    thr = claim.threshold
    other = {
        "<": lo >= thr if not isinstance(thr, tuple) else False,
        "<=": lo > thr if not isinstance(thr, tuple) else False,
        ">": hi <= thr if not isinstance(thr, tuple) else False,
        ">=": hi < thr if not isinstance(thr, tuple) else False,
        "within": isinstance(thr, tuple) and (hi < thr[0] or lo > thr[1]),
    }[claim.relation]
    return "fails" if other else "inconclusive"


def _value(row: dict[str, Any] | None, metric: str, results: dict[str, dict[str, Any]]) -> tuple[float | None, str]:
    """(metric value, "") of a case's results row, or (None, why it is left out)."""
    res = results.get(row["case_id"]) if row is not None else None
    if res is None:
        return None, "did not finish"
    status = res.get("status")
    if status != "ok":
        return None, f"{status}" + (f": {res['error']}" if res.get("error") else "")
    v = res.get(metric)
    if v is None or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None, f"{metric} undefined for this run"
    return float(v), ""


def judge(
    claim: Claim,
    rows: list[dict[str, Any]],
    override_keys: Sequence[str],
    confidence: float = 0.95,
    *,
    results: Sequence[dict[str, Any]] | None = None,
    n_resamples: int = N_RESAMPLES,
) -> Verdict:
    """Judge one claim. ``rows`` pair the cases (:func:`case_rows`, or the results rows themselves); ``results``
    (default: ``rows``) are the results rows with the metric values, by ``case_id``; a case without one did not
    finish. Raises ConfigError when the pairing fails (:func:`pair_rows`), when no result has the claim's metric
    column, or an ``against`` value is not > 0 and finite."""
    results = rows if results is None else results
    by_id = {r["case_id"]: r for r in results}
    if results and not any(claim.metric in r for r in results):
        from .batch import FIXED_COLUMNS

        skip = {*FIXED_COLUMNS, *override_keys}
        metrics = sorted({k for r in results for k in r if k not in skip and "." not in k})
        close = difflib.get_close_matches(claim.metric, metrics, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(
            f"claim.{claim.id}.metric",
            f"unknown metric {claim.metric!r}: no results column{hint}; the metrics: {', '.join(metrics)}",
        )
    matched = pair_rows(claim, rows, override_keys)
    # the rows are named by the pairing columns that tell the pairs apart (a seed), not by those all share
    pkeys = _telling([r for r, _ in matched], pair_keys(claim, override_keys))
    pairs: list[Pair] = []
    subject_failed = False
    for srow, arow in matched:
        s, s_why = _value(srow, claim.metric, by_id)
        if arow is None:
            a, a_why = claim.against, ""
        else:
            a, a_why = _value(arow, claim.metric, by_id)
        sdesc = describe_row(srow, pkeys)
        adesc = describe_row(arow, pkeys) if arow is not None else None
        if s is None or a is None:
            why = "; ".join(
                w for w in (f"subject {s_why}" if s is None else "", f"against {a_why}" if a is None else "") if w
            )
            subject_failed |= s is None and not s_why.endswith("undefined for this run")
            pairs.append(Pair(sdesc, adesc, s, a, None, why, _key_text(srow, pkeys)))
            continue
        if not (a > 0 and math.isfinite(a)):
            raise ConfigError(
                f"claim.{claim.id}",
                f"{claim.metric} of the against row {adesc} is {a!r}: a ratio needs a value > 0 "
                f"(the subject row {sdesc})",
            )
        pairs.append(Pair(sdesc, adesc, s, a, s / a, None, _key_text(srow, pkeys)))
    used = [p.ratio for p in pairs if p.left_out is None]
    left_out = len(pairs) - len(used)
    if used:
        mean, lo, hi = ratio_statistic(used, confidence, n_resamples=n_resamples)
        if lo is None:
            verdict = "holds" if claim.on_claimed_side(mean) else "fails"
        else:
            verdict = _interval_verdict(claim, lo, hi)
        share = sum(claim.on_claimed_side(r) for r in used) / len(used)
        rmin, rmax = min(used), max(used)
    else:
        mean = lo = hi = share = rmin = rmax = None
        verdict = "inconclusive"
    if left_out:
        if claim.failed == "fails" and subject_failed:
            verdict = "fails"
        elif claim.failed != "ignore" and verdict == "holds":
            verdict = "inconclusive"
    return Verdict(claim, confidence, tuple(pairs), verdict, mean, lo, hi, share, rmin, rmax)


def paired_ratio(
    rows: list[dict[str, Any]],
    metric: str,
    *,
    subject: dict[str, Any],
    against: dict[str, Any],
    pair_on: Sequence[str],
    where: dict[str, Any] | None = None,
    confidence: float = 0.95,
) -> Verdict | None:
    """The paired statistic of ``subject``'s rows over ``against``'s (equal on ``pair_on``) for a table of rows,
    as a claim "subject < against" judges it, failed pairs left out: the report's and the table scripts' paired
    comparisons. None where the rows do not pair one to one, lack the metric, or a value of ``against`` is 0."""
    claim = Claim(
        id="paired",
        text="",
        metric=metric,
        subject=subject,
        against=against,
        relation="<",
        where=where or {},
        pair_on=tuple(pair_on),
        failed="ignore",
    )
    try:
        v = judge(claim, rows, [], confidence)
    except ConfigError:
        return None
    return v if v.mean_ratio is not None else None


# ------------------------------------------------------------------------------------------------ the outputs


def _g(v: float | None) -> str:
    return "–" if v is None else f"{v:.3g}"


def ratio_cell(v: Verdict) -> str:
    """``0.75 [0.73, 0.78]``: the mean ratio and its interval (one pair, or none: the value alone)."""
    if v.mean_ratio is None:
        return "–"
    if v.ci_low is None:
        return f"{_g(v.mean_ratio)} (one pair)"
    return f"{_g(v.mean_ratio)} [{_g(v.ci_low)}, {_g(v.ci_high)}]"


def verdicts_markdown(verdicts: Sequence[Verdict]) -> list[str]:
    """The verdicts as a Markdown table: one row per claim."""
    if not verdicts:
        return []
    conf = verdicts[0].confidence
    header = [
        "id",
        "claim",
        "metric",
        "ratio",
        "pairs",
        f"mean ratio [{conf:.0%} CI]",
        "share",
        "min-max",
        "verdict",
    ]
    rows = []
    for v in verdicts:
        c = v.claim
        against = f"{c.against:.4g}" if isinstance(c.against, float) else _selector_text(c.against)
        relation = f"{_selector_text(c.subject)} / {against} {c.relation_text()}"
        pairs = f"{len(v.used)}" + (f" ({len(v.left_out)} left out)" if v.left_out else "")
        rows.append(
            [
                c.id,
                c.text,
                c.metric,
                relation,
                pairs,
                ratio_cell(v),
                "–" if v.share is None else f"{v.share:.0%}",
                "–" if v.min_ratio is None else f"{_g(v.min_ratio)}-{_g(v.max_ratio)}",
                f"**{v.verdict}**",
            ]
        )
    return markdown.table(header, rows)


def _plot(v: Verdict, path: Path) -> None:
    """Each pair's subject and against values side by side with the threshold (left); each r_i with the
    threshold and the mean's interval (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .batch.results import metric_unit

    c = v.claim
    pairs = list(v.pairs)
    n = len(pairs)
    x = np.arange(n)
    unit = metric_unit(c.metric)
    fig, (ax, axr) = plt.subplots(1, 2, figsize=(min(4 + 0.45 * n, 16) + 4, 4.2), width_ratios=[max(n, 2), 3])
    s = np.array([np.nan if p.subject_value is None else p.subject_value for p in pairs])
    a = np.array([np.nan if p.against_value is None else p.against_value for p in pairs])
    w = 0.4
    ax.bar(x - w / 2, s, w, label=f"subject: {_selector_text(c.subject)}", color="tab:blue")
    ax.bar(
        x + w / 2,
        a,
        w,
        label=f"against: {_selector_text(c.against) if isinstance(c.against, dict) else c.against}",
        color="tab:grey",
    )
    thr = c.threshold
    for t in thr if isinstance(thr, tuple) else (thr,):
        ax.hlines(t * a, x - w, x + w, colors="tab:red", linewidth=1.5, label=None)
    ax.plot([], [], color="tab:red", label=f"threshold: against x {c.relation_text()}")
    for i, p in enumerate(pairs):
        if p.left_out is not None:
            ax.annotate("left out", (i, 0), ha="center", va="bottom", rotation=90, color="tab:red", fontsize=8)
    ax.set_xticks(
        x,
        [p.key or str(i + 1) for i, p in enumerate(pairs)],
        rotation=60 if n > 3 else 0,
        ha="right" if n > 3 else "center",
        fontsize=7,
    )
    ax.set_ylabel(f"{c.metric} ({unit})" if unit else c.metric)
    ax.legend(fontsize=7)
    ax.set_title(c.id, fontsize=10)
    used = [p.ratio for p in pairs if p.ratio is not None]
    axr.plot(np.arange(len(used)), used, "o", color="tab:blue", label="r_i = subject / against")
    for t in thr if isinstance(thr, tuple) else (thr,):
        axr.axhline(t, color="tab:red", linewidth=1.5)
    if v.mean_ratio is not None:
        axr.axhline(v.mean_ratio, color="k", linewidth=1, label=f"mean {ratio_cell(v)}")
        if v.ci_low is not None:
            axr.axhspan(v.ci_low, v.ci_high, color="k", alpha=0.15, label=f"{v.confidence:.0%} interval")
    axr.set_xlabel("pair")
    axr.set_ylabel("ratio (1)")
    axr.set_title(f"{v.verdict} ({len(used)} pairs)", fontsize=10)
    axr.legend(fontsize=7)
    fig.tight_layout()
    from .io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def check(
    claims: ClaimsFile,
    out_dir: str | Path,
    *,
    from_dir: str | Path | None = None,
    run_missing: bool = False,
    engine: str = "local",
    workers: int | None = None,
    address: str | None = None,
    resume: bool = False,
    progress: bool = True,
    accept_changed_module: bool = False,
) -> tuple[list[Verdict], int]:
    """``tsfnn check``: run the cases the claims need (``out_dir/batch``, by :func:`tsfnn.batch.run_batch`), or
    take them from the batch folder ``from_dir`` (the cases it lacks: an error, or run into ``out_dir/batch``
    with ``run_missing``); judge every claim; write ``verdicts.md``, ``verdicts.json`` and ``claims/<id>.png``.

    Returns the verdicts and the exit code: 0 every claim holds, 1 any fails or is inconclusive, 130 the batch was
    interrupted (nothing judged). Raises ConfigError for bad arguments (before anything is written) and for a
    claim that the results cannot judge (a metric column no row has, an ``against`` value <= 0).
    """
    import dataclasses as dc

    from . import __version__
    from .batch import read_results, run_batch
    from .io import atomic_write_text

    out = Path(out_dir)
    sweep = claims.sweep
    batch_dir = out / "batch"
    results: list[dict[str, Any]] = []
    batches: list[Path] = []
    todo = sweep
    if from_dir is not None:
        from_dir = Path(from_dir)
        if from_dir.resolve() == batch_dir.resolve():
            raise ConfigError("--from", f"{from_dir} is this check's own batch folder; use --resume")
        ids = {c.case_id for c in sweep.cases}
        results = [r for r in read_results(from_dir).to_pylist() if r["case_id"] in ids]
        batches.append(from_dir)
        have = {r["case_id"] for r in results}
        missing = tuple(c for c in sweep.cases if c.case_id not in have)
        if missing and not run_missing:
            rows = {r["case_id"]: r for r in case_rows(sweep)}
            named = "; ".join(describe_row(rows[c.case_id], sweep.override_keys) for c in missing[:3])
            more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
            raise ConfigError(
                "--from",
                f"{from_dir} lacks {len(missing)} of the sweep's {len(sweep.cases)} cases ({named}{more}); "
                "run them into --out with --run-missing",
            )
        todo = dc.replace(sweep, cases=missing) if missing else None
    elif run_missing:
        raise ConfigError("--run-missing", "runs what the --from batch lacks: it needs --from")
    if todo is not None:
        result = run_batch(
            todo,
            batch_dir,
            engine=engine,
            workers=workers,
            address=address,
            resume=resume,
            progress=progress,
            accept_changed_module=accept_changed_module,
        )
        if result.interrupted:
            return [], 130
        results += read_results(batch_dir).to_pylist()
        batches.append(batch_dir)
    rows = case_rows(sweep)
    verdicts = [judge(c, rows, sweep.override_keys, claims.confidence, results=results) for c in claims.claims]

    lines = [
        f"# Verdicts: {claims.path.name if claims.path else 'claims'}",
        "",
        f"The sweep {sweep.name} ({len(sweep.cases)} cases); each claim's statistic is the mean over its pairs of"
        f" r = subject / against, with its {claims.confidence:.0%} BCa bootstrap interval ({N_RESAMPLES} resamples);"
        " share: the pairs on the claimed side.",
        "",
        *verdicts_markdown(verdicts),
    ]
    notes = [
        f"- {v.claim.id}: left out {p.subject}" + (f" / {p.against}" if p.against else "") + f": {p.left_out}"
        for v in verdicts
        for p in v.left_out
    ]
    if notes:
        lines += ["", "Left-out pairs:", "", *notes]
    text = "\n".join(lines) + "\n"
    provenance = {}
    for b in batches:
        resolved = b / "sweep.resolved.toml"
        if resolved.is_file():
            import tomllib

            provenance[str(b)] = tomllib.loads(resolved.read_text()).get("provenance", {})
    from .io import json_safe

    doc = {
        "tsfnn": __version__,
        "claims_file": str(claims.path.resolve()) if claims.path else None,
        "sweep": sweep.name,
        "confidence": claims.confidence,
        "n_resamples": N_RESAMPLES,
        "seed": SEED,
        "batches": {str(b): provenance.get(str(b), {}) for b in batches},
        "claims": [v.as_dict() for v in verdicts],
    }
    (out / "claims").mkdir(parents=True, exist_ok=True)
    for v in verdicts:
        _plot(v, out / "claims" / f"{v.claim.id}.png")
    atomic_write_text(out / "verdicts.json", json.dumps(json_safe(doc), indent=1, allow_nan=False) + "\n")
    atomic_write_text(out / "verdicts.md", text)
    return verdicts, 0 if all(v.verdict == "holds" for v in verdicts) else 1


def summary(verdicts: Sequence[Verdict]) -> str:
    """One line: how many hold, and which fail or are inconclusive."""
    n = len(verdicts)
    held = sum(v.verdict == "holds" for v in verdicts)
    parts = [f"{held} of {n} claims hold"]
    for what in ("fails", "inconclusive"):
        ids = [v.claim.id for v in verdicts if v.verdict == what]
        if ids:
            parts.append(f"{what}: {', '.join(ids)}")
    return "; ".join(parts)
