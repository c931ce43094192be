"""Claims: the paired statistic against known truths, pairing, left-out pairs, bad claims files, `tsfnn check`."""

import dataclasses
import json
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm

from tsfnn.claims import Claim, judge, load_claims, ratio_statistic
from tsfnn.cli import main as cli_main
from tsfnn.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]
KEYS = ["controller.type", "road.seed", "faults"]  # the override columns of the synthetic tables


def rows_of(against: dict, ratios: dict, *, status: dict | None = None, metric: str = "m_x") -> list[dict]:
    """A results table of two controllers: passive (the against side) with values ``against[key]``, skyhook with
    ``ratios[key] * against[key]``; key = (seed, fault factor). The ``controller.k`` column differs between them
    (a controller's parameter, never a pairing column)."""
    rows = []
    status = status or {}
    for (seed, factor), a in against.items():
        faults = "[]" if factor == 1 else f"[{{ time = 1.0, K_a_factor = {factor:.1f} }}]"
        for label, value, k in (("passive", a, None), ("skyhook", ratios[(seed, factor)] * a, 2.0)):
            st = status.get((label, seed, factor), "ok")
            rows.append(
                {
                    "case_id": f"{label}-{seed}-{factor}",
                    "status": st,
                    "error": None if st == "ok" else "diverged at t = 0.3 s",
                    "name": None,
                    "label": label,
                    "controller.type": label,
                    "controller.k": k,
                    "road.seed": seed,
                    "faults": faults,
                    metric: value if st == "ok" else None,
                }
            )
    return rows


def claim(**kw) -> Claim:
    base = dict(
        id="c", text="t", metric="m_x", subject={"label": "skyhook"}, against={"label": "passive"}, relation="<"
    )
    return Claim(**{**base, **kw})


def table(ratios, seed=0):
    """Against values that differ per pair (so that a wrong pairing gives other ratios), subject = r * against."""
    rng = np.random.default_rng(seed)
    keys = [(s, 1) for s in range(len(ratios))]
    return rows_of({k: rng.uniform(1.0, 3.0) for k in keys}, dict(zip(keys, ratios)))


# ------------------------------------------------------------------------------------------------ the statistic


@pytest.mark.slow
def test_the_interval_covers_the_true_mean_ratio_in_about_confidence_of_1000_repetitions():
    # 1000 synthetic tables of 100 pairs, r_i ~ N(0.9, 0.05): the true mean ratio is 0.9. Here 2000 bootstrap
    # resamples instead of 10,000 (the claims' default), to keep the test at seconds: the resample count moves the
    # interval's Monte Carlo error, not its coverage. 100 pairs, not 30: a bootstrap interval of the mean is about
    # mean +- z s / sqrt(n) with the 1/n standard deviation, whose coverage is P(|t_(n-1)| < z sqrt((n-1)/n)):
    # 0.936 for 30 pairs (measured here: 0.929), 0.946 for 100, within the binomial error of 0.95.
    rng = np.random.default_rng(7)
    reps, n, conf = 1000, 100, 0.95
    covered = 0
    for _ in range(reps):
        a = rng.uniform(1.0, 3.0, n)
        s = a * rng.normal(0.9, 0.05, n)
        _, lo, hi = ratio_statistic(s / a, conf, n_resamples=2000)
        covered += lo <= 0.9 <= hi
    se = math.sqrt(conf * (1 - conf) / reps)  # binomial standard error of the coverage, 0.0069
    assert abs(covered / reps - conf) <= 3 * se, covered


def test_a_clear_effect_holds_and_a_clear_opposite_fails():
    better = judge(claim(), table([0.70, 0.72, 0.68, 0.71, 0.69]), KEYS)
    assert better.verdict == "holds" and better.ci_high < 1 and better.share == 1.0
    assert better.mean_ratio == pytest.approx(0.70)
    assert (better.min_ratio, better.max_ratio) == pytest.approx((0.68, 0.72))
    worse = judge(claim(), table([1.30, 1.32, 1.28, 1.31, 1.29]), KEYS)
    assert worse.verdict == "fails" and worse.ci_low > 1 and worse.share == 0.0


def test_an_effect_inside_the_noise_is_inconclusive_with_3_pairs_and_holds_with_300():
    # r_i = 0.98 + 0.1 z_i with z_i the normal quantiles: mean 0.98, spread 0.1, exactly
    def effect(n):
        z = norm.ppf((np.arange(n) + 0.5) / n)
        return list(0.98 + 0.1 * (z - z.mean()) / z.std())

    few = judge(claim(), table(effect(3)), KEYS)
    assert few.verdict == "inconclusive" and few.ci_low < 1 < few.ci_high
    many = judge(claim(), table(effect(300)), KEYS)
    assert many.verdict == "holds" and many.ci_high < 1 and many.mean_ratio == pytest.approx(0.98)
    assert 0.5 < many.share < 0.7  # most pairs better, many not: the probability of improvement


def test_the_threshold_follows_the_margin_and_the_tolerance():
    rows = table([0.85, 0.86, 0.84, 0.85])
    assert judge(claim(margin=0.1), rows, KEYS).verdict == "holds"  # 0.85 < 0.9
    assert judge(claim(margin=0.2), rows, KEYS).verdict == "fails"  # not < 0.8
    assert judge(claim(relation=">", margin=0.0), rows, KEYS).verdict == "fails"
    assert judge(claim(relation="within", tolerance=0.2), rows, KEYS).verdict == "holds"
    assert judge(claim(relation="within", tolerance=0.1), rows, KEYS).verdict == "fails"  # wholly below 0.9
    assert judge(claim(relation="within", tolerance=0.15), rows, KEYS).verdict == "inconclusive"  # 0.85 on it


def test_one_pair_is_judged_by_its_value_without_an_interval():
    v = judge(claim(), table([0.9]), KEYS)
    assert v.verdict == "holds" and v.ci_low is None and v.ci_high is None and len(v.used) == 1
    assert judge(claim(), table([1.1]), KEYS).verdict == "fails"


def test_against_a_number_every_subject_row_is_a_pair():
    rows = table([0.5, 0.6, 0.7])
    values = [r["m_x"] for r in rows if r["label"] == "skyhook"]
    v = judge(claim(against=10.0, relation="<="), rows, KEYS)
    assert [p.ratio for p in v.pairs] == pytest.approx([x / 10.0 for x in values])
    assert v.verdict == "holds"


def test_equal_ratios_have_a_point_interval():
    assert ratio_statistic([0.0, 0.0, 0.0]) == (0.0, 0.0, 0.0)
    assert ratio_statistic([2.0]) == (2.0, None, None)


# ------------------------------------------------------------------------------------------------ pairing


def test_rows_pair_on_the_same_seed_and_the_same_fault_factor_whatever_the_controller_parameters():
    against = {(s, f): 1.0 + s + 10 * f for s in (0, 1, 2) for f in (1, 50)}  # every pair's divisor different
    ratios = {(s, f): 0.5 + 0.01 * s + 0.1 * (f == 50) for s in (0, 1, 2) for f in (1, 50)}
    rows = rows_of(against, ratios)
    v = judge(claim(), rows, KEYS)
    got = sorted(p.ratio for p in v.pairs)
    assert got == pytest.approx(sorted(ratios.values()))  # a wrong pairing would mix the divisors
    nominal = judge(claim(where={"faults": []}), rows, KEYS)
    assert sorted(p.ratio for p in nominal.pairs) == pytest.approx([0.5, 0.51, 0.52])
    faulted = judge(claim(where={"faults.0.K_a_factor": 50.0}), rows, KEYS)  # a path into the faults column
    assert sorted(p.ratio for p in faulted.pairs) == pytest.approx([0.6, 0.61, 0.62])
    assert all("seed" in p.subject for p in faulted.pairs)  # rows are named by what tells them apart


def test_pair_on_names_the_columns_and_a_missing_or_double_partner_is_an_error():
    against = {(s, f): 1.0 + s for s in (0, 1) for f in (1, 50)}
    rows = rows_of(against, {k: 0.8 for k in against})
    with pytest.raises(ConfigError, match=r"claim\.c: the subject row skyhook .* has 2 partners .*road\.seed"):
        judge(claim(pair_on=["road.seed"]), rows, KEYS)  # each seed has a nominal and a faulted passive row
    assert judge(claim(pair_on=["road.seed", "faults"]), rows, KEYS).verdict == "holds"
    lonely = [r for r in rows if not (r["label"] == "passive" and r["road.seed"] == 1)]
    with pytest.raises(ConfigError, match=r"claim\.c: the subject row skyhook \(road.seed = 1.*has no partner"):
        judge(claim(), lonely, KEYS)


# ------------------------------------------------------------------------------------------------ left-out pairs


def test_a_failed_case_is_left_out_and_named_and_caps_the_verdict():
    keys = [(s, 1) for s in range(6)]
    against = {k: 2.0 for k in keys}
    ratios = {k: 0.7 + 0.01 * k[0] for k in keys}
    failed_subject = rows_of(against, ratios, status={("skyhook", 2, 1): "diverged"})
    v = judge(claim(), failed_subject, KEYS)
    assert v.verdict == "inconclusive" and len(v.used) == 5 and len(v.left_out) == 1
    assert "subject diverged" in v.left_out[0].left_out and "road.seed = 2" in v.left_out[0].subject
    assert judge(claim(failed="ignore"), failed_subject, KEYS).verdict == "holds"
    assert judge(claim(failed="fails"), failed_subject, KEYS).verdict == "fails"
    failed_against = rows_of(against, ratios, status={("passive", 2, 1): "error"})
    assert judge(claim(failed="fails"), failed_against, KEYS).verdict == "inconclusive"  # not the subject's fault
    unfinished = [r for r in rows_of(against, ratios) if r["case_id"] != "skyhook-3-1"]
    pairing = rows_of(against, ratios)
    v = judge(claim(), pairing, KEYS, results=unfinished)
    assert v.verdict == "inconclusive" and "did not finish" in v.left_out[0].left_out
    opposite = rows_of(against, {k: 1.3 for k in keys}, status={("skyhook", 2, 1): "diverged"})
    assert judge(claim(), opposite, KEYS).verdict == "fails"  # at most inconclusive: a fail stays a fail


def test_a_zero_against_value_is_that_pairs_error_and_a_missing_metric_a_claim_error():
    rows = table([0.5, 0.6])
    rows[0]["m_x"] = 0.0  # passive seed 0
    with pytest.raises(ConfigError, match=r"claim\.c: m_x of the against row passive .* is 0\.0: a ratio needs"):
        judge(claim(), rows, KEYS)
    with pytest.raises(ConfigError, match=r"claim\.c\.metric: unknown metric.*did you mean 'm_x'"):
        judge(claim(metric="m_y"), table([0.5]), KEYS)


# ------------------------------------------------------------------------------------------------ the file and check

BASE = """
[sim]
duration = 0.5
[road]
type = "iso8608"
speed = 20.0
road_class = "C"
[controller]
type = "passive"
"""

SWEEP = """
base = "base.toml"
seeds = [0, 1, 2]
seed_keys = ["road.seed"]

[[cases]]
name = "passive"

[[cases]]
name = "skyhook"
"controller.type" = "skyhook"
"""

CLAIMS = """
sweep = "sweep.toml"

[[claim]]
id = "comfort"
text = "skyhook rides better than passive"
metric = "ddzs_wk_rms_mps2"
subject = { label = "skyhook" }
against = { label = "passive" }
relation = "<"

[[claim]]
id = "limit"
text = "skyhook stays within 3000 N"
metric = "u_peak_N"
subject = { label = "skyhook" }
against = 3000.0
relation = "<="
"""

FAILING = """
[[claim]]
id = "worse"
text = "skyhook rides worse than passive"
metric = "ddzs_wk_rms_mps2"
subject = { label = "skyhook" }
against = { label = "passive" }
relation = ">"
"""


def write(folder: Path, claims: str = CLAIMS) -> Path:
    (folder / "base.toml").write_text(BASE)
    (folder / "sweep.toml").write_text(SWEEP)
    path = folder / "claims.toml"
    path.write_text(textwrap.dedent(claims))
    return path


BAD = [
    ("", "sweep: missing"),
    ('sweep = 3\n[[claim]]\nid = "a"', "sweep: must be a path string or a table"),
    ('sweep = "nope.toml"', "nope.toml: file not found"),
    ('sweep = "sweep.toml"\nconfidence = 1.5', "confidence: must be a number between 0 and 1"),
    ('sweep = "sweep.toml"\nclaims = []', "claims: unknown claims-file key (did you mean 'claim'?)"),
    ('sweep = "sweep.toml"', "claim: missing"),
    ('sweep = "sweep.toml"\n[[claim]]\nid = "a b"', "claim.0.id: must be a string of letters"),
    ('sweep = "sweep.toml"\n[[claim]]\nid = "a"\ntxt = 1', "claim.a.txt: unknown claim key (did you mean 'text'?)"),
    ('sweep = "sweep.toml"\n[[claim]]\nid = "a"\nmetric = "x"', "claim.a.text: must be a non-empty string"),
]
CLAIM = {
    "id": '"a"',
    "text": '"t"',
    "metric": '"ddzs_wk_rms_mps2"',
    "subject": '{ label = "skyhook" }',
    "against": '{ label = "passive" }',
    "relation": '"<"',
}
for changes, expected in [
    ({"metric": None}, "claim.a.metric: must be a non-empty string"),
    ({"subject": "[1]"}, "claim.a.subject: must be a table"),
    ({"against": "0.0"}, "claim.a.against: a number must be finite and > 0"),
    ({"against": '"passive"'}, "claim.a.against: must be a table of column = value or a number"),
    ({"where": "3"}, "claim.a.where: must be a table"),
    ({"relation": '"lt"'}, "claim.a.relation: must be one of <, <=, >, >=, within"),
    ({"relation": '"within"'}, 'claim.a.tolerance: missing: "within" needs a tolerance'),
    ({"relation": '"within"', "tolerance": "0.1", "margin": "0.1"}, 'claim.a.margin: "within" has a tolerance'),
    ({"tolerance": "0.1"}, 'claim.a.tolerance: only "within" has a tolerance'),
    ({"margin": "-0.1"}, "claim.a.margin: must be a number >= 0"),
    ({"margin": "1.0"}, "claim.a.margin: must be < 1 with '<'"),
    ({"against": "1.0", "pair_on": '["road.seed"]'}, "claim.a.pair_on: against a number there is nothing to pair"),
    ({"pair_on": '"road.seed"'}, "claim.a.pair_on: must be a list of column names"),
    ({"failed": '"count"'}, "claim.a.failed: must be one of inconclusive, fails, ignore"),
    ({"subject": '{ label = "groundhook" }'}, 'claim.a.subject: no case matches { label = "groundhook" }'),
    ({"subject": '{ lable = "skyhook" }'}, "claim.a.subject.lable: unknown column (did you mean 'label'?)"),
    ({"where": '{ "road.seed" = 7 }'}, "claim.a.subject: no case matches"),
    ({"pair_on": '["sim.seed"]'}, "claim.a.pair_on: 'sim.seed' is not a column"),
    ({"pair_on": "[]"}, "claim.a: the subject row skyhook (road.seed = 0) [case"),
    ({"against": '{ "controller.type" = "skyhook" }'}, "claim.a.against: selects a subject row too"),
]:
    fields = {**CLAIM, **changes}
    body = "\n".join(f"{k} = {v}" for k, v in fields.items() if v is not None)
    BAD.append((f'sweep = "sweep.toml"\n[[claim]]\n{body}', expected))
BAD.append(
    (
        'sweep = "sweep.toml"\n'
        + "[[claim]]\n"
        + "\n".join(f"{k} = {v}" for k, v in CLAIM.items())
        + "\n"
        + "[[claim]]\n"
        + "\n".join(f"{k} = {v}" for k, v in CLAIM.items()),
        "claim.1.id: 'a' is the id of an earlier",
    )
)
BAD.append(("[sweep]\nbase = 'base.toml'\nrepeat = 2\n[[claim]]\nid = 'a'", "sweep.repeat: unknown sweep key"))


@pytest.mark.parametrize("text, expected", BAD, ids=[e.split(":")[0] + f"-{i}" for i, (_, e) in enumerate(BAD)])
def test_a_bad_claims_file_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, text, expected):
    path = write(tmp_path, text)
    out = tmp_path / "out"
    assert cli_main(["check", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected in err, err
    assert "Traceback" not in err and not out.exists()


def test_the_claims_file_reads_an_inline_sweep(tmp_path):
    (tmp_path / "base.toml").write_text(BASE)
    inline = "[sweep]\n" + SWEEP.replace("[[cases]]", "[[sweep.cases]]") + CLAIMS.replace('sweep = "sweep.toml"', "")
    path = tmp_path / "claims.toml"
    path.write_text(inline)
    claims = load_claims(path)
    assert len(claims.sweep.cases) == 6 and [c.id for c in claims.claims] == ["comfort", "limit"]
    assert claims.confidence == 0.95


@pytest.fixture(scope="module")
def checked(tmp_path_factory):
    """One check of the tiny sweep (passive and skyhook, 3 road seeds, 0.5 s), local pool: (folder, exit code)."""
    folder = tmp_path_factory.mktemp("check")
    path = write(folder, CLAIMS + FAILING)
    code = cli_main(["check", str(path), "--out", str(folder / "out"), "--workers", "2", "--quiet"])
    return folder, path, code


def test_check_runs_the_sweep_and_writes_the_verdicts(checked, capsys):
    folder, path, code = checked
    out = folder / "out"
    assert code == 1  # "worse" fails
    doc = json.loads((out / "verdicts.json").read_text())
    by_id = {c["id"]: c for c in doc["claims"]}
    assert by_id["comfort"]["verdict"] == "holds" and by_id["comfort"]["pairs"] == 3
    assert by_id["worse"]["verdict"] == "fails"
    assert by_id["limit"]["verdict"] == "holds" and by_id["limit"]["threshold"] == 1.0
    c = by_id["comfort"]
    assert c["ci_low"] <= c["mean_ratio"] <= c["ci_high"] < 1 and c["share"] == 1.0
    ratios = [p["ratio"] for p in c["pair"]]
    assert c["mean_ratio"] == pytest.approx(np.mean(ratios))
    assert all(p["ratio"] == pytest.approx(p["subject_value"] / p["against_value"]) for p in c["pair"])
    assert doc["tsfnn"] and doc["n_resamples"] == 10_000
    assert all("tsfnn" in prov for prov in doc["batches"].values())  # the batch's provenance
    md = (out / "verdicts.md").read_text()
    assert "| comfort |" in md and "**holds**" in md and "**fails**" in md
    for cid in ("comfort", "limit", "worse"):
        assert (out / "claims" / f"{cid}.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "batch" / "results.parquet").is_file()


def test_check_from_a_batch_judges_it_without_running(checked, tmp_path, capsys):
    folder, path, _ = checked
    out = tmp_path / "again"
    only_comfort = write(tmp_path, CLAIMS.split('[[claim]]\nid = "limit"')[0])
    assert cli_main(["check", str(only_comfort), "--out", str(out), "--from", str(folder / "out" / "batch")]) == 0
    captured = capsys.readouterr()
    assert "| comfort |" in captured.out and "1 of 1 claims hold" in captured.err
    assert not (out / "batch").exists()  # nothing ran
    first = json.loads((folder / "out" / "verdicts.json").read_text())["claims"][0]
    again = json.loads((out / "verdicts.json").read_text())["claims"][0]
    assert again["mean_ratio"] == first["mean_ratio"] and again["ci_low"] == first["ci_low"]  # deterministic


def test_check_from_a_batch_lacking_cases_names_them_or_runs_them(checked, tmp_path, capsys):
    folder, _, _ = checked
    more = write(tmp_path, CLAIMS)
    (tmp_path / "sweep.toml").write_text(SWEEP.replace("[0, 1, 2]", "[0, 1, 2, 3]"))
    out = tmp_path / "out"
    batch = str(folder / "out" / "batch")
    assert cli_main(["check", str(more), "--out", str(out), "--from", batch, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--from:" in err and "lacks 2 of the sweep's 8 cases" in err and "road.seed = 3" in err
    assert not out.exists()
    assert cli_main(["check", str(more), "--out", str(out), "--from", batch, "--run-missing", "--quiet"]) == 0
    doc = json.loads((out / "verdicts.json").read_text())
    assert doc["claims"][0]["pairs"] == 4
    assert (out / "batch" / "sweep.resolved.toml").read_text().count("[[case]]") == 2  # only the missing ran


def test_check_again_needs_resume_and_resume_runs_nothing(checked, capsys):
    folder, path, _ = checked
    out = folder / "out"
    assert cli_main(["check", str(path), "--out", str(out), "--quiet"]) == 2
    assert "--resume" in capsys.readouterr().err
    stamps = {f: f.stat().st_mtime_ns for f in (out / "batch" / "cases").glob("*.json")}
    assert cli_main(["check", str(path), "--out", str(out), "--resume", "--quiet"]) == 1
    assert {f: f.stat().st_mtime_ns for f in (out / "batch" / "cases").glob("*.json")} == stamps


def test_a_metric_the_rows_lack_is_exit_2(checked, tmp_path, capsys):
    folder, _, _ = checked
    bad = write(tmp_path, CLAIMS.replace('metric = "u_peak_N"', 'metric = "u_peek_N"'))
    assert cli_main(["check", str(bad), "--out", str(tmp_path / "o"), "--from", str(folder / "out" / "batch")]) == 2
    err = capsys.readouterr().err
    assert "claim.limit.metric: unknown metric" in err and "'u_peak_N'" in err
    assert not (tmp_path / "o" / "verdicts.md").exists()


@pytest.mark.ray
def test_check_on_ray_gives_the_local_verdicts(checked, tmp_path):
    pytest.importorskip("ray")
    folder, path, _ = checked
    out = tmp_path / "ray"
    assert cli_main(["check", str(path), "--out", str(out), "--engine", "ray", "--workers", "2", "--quiet"]) == 1
    local = json.loads((folder / "out" / "verdicts.json").read_text())["claims"]
    ray = json.loads((out / "verdicts.json").read_text())["claims"]
    assert [(c["id"], c["verdict"], c["mean_ratio"], c["ci_low"]) for c in ray] == [
        (c["id"], c["verdict"], c["mean_ratio"], c["ci_low"]) for c in local
    ]


# ------------------------------------------------------------------------------------------------ the report


def test_the_report_pairs_each_line_with_passive_on_the_seed_with_the_claims_statistic():
    from tsfnn import report

    rows = []
    for seed in range(5):
        for name, wk in (("passive", 1.0 + seed), ("skyhook", 0.6 * (1.0 + seed) + 0.01 * seed), ("lone", 2.0)):
            if name == "lone" and seed > 0:
                continue  # one case, seed 0: one pair
            rows.append(
                {
                    "case_id": f"{name}{seed}",
                    "status": "ok",
                    "name": name,
                    "_label": name,
                    "road.seed": seed,
                    "ddzs_wk_rms_mps2": wk,
                    "u_peak_N": 0.0 if name == "passive" else 100.0,
                }
            )
    groups = {}
    for r in rows:
        groups.setdefault((r["_label"],), []).append(r)
    s = {
        "rows": rows,
        "label_key": "name",
        "labels": ["lone", "passive", "skyhook"],
        "swept": [],
        "seed_keys": ["road.seed"],
        "metric_keys": ["ddzs_wk_rms_mps2", "u_peak_N"],
        "groups": groups,
    }
    ref, table = report.paired_rows(s, ["ddzs_wk_rms_mps2", "u_peak_N"])
    assert ref == "passive"
    by = {row[0]: row[1:] for row in table}
    ratios = [(0.6 * (1.0 + k) + 0.01 * k) / (1.0 + k) for k in range(5)]
    paired = claim(metric="ddzs_wk_rms_mps2", subject={"name": "skyhook"}, against={"name": "passive"})
    v = judge(dataclasses.replace(paired, pair_on=("road.seed",)), rows, [])
    assert v.mean_ratio == pytest.approx(np.mean(ratios))
    assert by["skyhook"][0].startswith(f"{v.mean_ratio:.3g} [{v.ci_low:.3g}, {v.ci_high:.3g}]")
    assert by["skyhook"][0].endswith("100% of 5")
    assert by["skyhook"][1] == "–"  # passive's force is 0: no ratio
    assert by["lone"][0] == "2 (one pair), 0% of 1"
    assert report.headline_metrics(["u_peak_N", "ddphi_we_rms_radps2", "seat_av_mps2"])[:2] == [
        "seat_av_mps2",
        "ddphi_we_rms_radps2",
    ]
    assert report.headline_metrics(["u_peak_N", "tire_load_dyn_ratio", "ddzs_wk_rms_mps2"])[:2] == [
        "ddzs_wk_rms_mps2",
        "tire_load_dyn_ratio",
    ]


def _script(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_table_scripts_paired_columns_are_the_claims_statistic(tmp_path):
    from tsfnn.batch.results import _write_results

    fault = "[{ time = 10.05, K_a_factor = 50.0, K_t_factor = 50.0 }]"
    rows = []
    for seed in range(4):
        for name, scale in (("passive", 1.0), ("lqr", 0.5 + 0.02 * seed)):
            for faults, extra in (("[]", 1.0), (fault, 3.0)):
                value = (1.0 + seed) * extra * scale
                rows.append(
                    {
                        "case_id": f"{name}{seed}{extra}",
                        "status": "ok",
                        "error": None,
                        "wall_s": 1.0,
                        "name": name,
                        "label": name,
                        "controller.type": name,
                        "road.seed": seed,
                        "faults": faults,
                        "metric:seat_av_mps2": value,
                    }
                )
    _write_results(tmp_path / "results.parquet", rows, ["faults", "road.seed"], ["road.seed"])
    text = _script("full_car_table").table(tmp_path)
    truth = ratio_statistic([0.5 + 0.02 * s for s in range(4)])
    expected = f"{truth[0]:.3g} [{truth[1]:.3g}, {truth[2]:.3g}] (0.5-0.56)"
    lqr = [line for line in text.splitlines() if "| lqr |" in line]
    assert len(lqr) == 2 and all(line.endswith(f"| {expected} |") for line in lqr), text
    # robustness.py --seeds-table names compare_seeds' cases <scenario>_<controller>
    for r in rows:
        r["name"] = r["label"] = f"iso_{r['name']}"
        r["metric:ddzs_wk_rms_mps2"] = r.pop("metric:seat_av_mps2")
    _write_results(tmp_path / "results.parquet", rows, ["faults", "road.seed"], ["road.seed"])
    table = _script("robustness").paired_table(tmp_path)
    body = [line for line in table.splitlines() if "| lqr |" in line]
    assert len(body) == 2 and all(f"| {expected} | 4 of 4 seeds |" in line for line in body), table
