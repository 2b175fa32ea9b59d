"""The numbers the docs quote from a committed study agree with that study's data.

README.md's headline table, docs/results.md, docs/sensitivity.md, docs/objectives.md,
docs/deviations.md and the sections of docs/performance.md about ``studies/bench``
and ``studies/table2*`` quote numbers from the committed JSON files under
``studies/`` (and, for paired differences, from ``table2_errors.npz``). Each quote is
listed here as a template with ``{}`` where a number stands, found in the markdown
(whitespace and line breaks do not matter) and compared with the value computed from
the data.

Rounding rule: a quoted number agrees with a value when it equals the value rounded to
the digits it shows, ``|quoted - value| <= 0.5 * 10**-decimals`` (for ``8.07e+03`` the
unit of the last digit is ``10**(3 - 2)``); thousands separators are ignored. Decision
times are quoted in ms, shares in percent. Regenerating a study without updating the
docs makes these tests fail. Tables are checked row by row: every row the data has
must be in the table, with every number of the checked columns.

Historical measurements in docs/performance.md (the earlier rounds, the ``v0.1``
section) and the non-study examples in docs/objectives.md (section 5's 50-trial
table, the worked examples, which tests/test_tutorial.py runs) are not committed
studies and are not checked here.
"""

from __future__ import annotations

import functools
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
GROUPS = ("I", "II", "III", "IV")
Z95 = 1.959963984540054  # the normal quantile of metrics.mean_confidence_interval

# A number: optional sign, digits with optional thousands separators, decimals and an
# exponent; not part of a name (p0_vel, m^2, pi/4); a factor's "x" (3.91x) may follow.
NUM = (
    r"(?<![\w.^/])([+-]?\d{1,3}(?:,\d{3})+(?:\.\d+)?|[+-]?\d+(?:\.\d+)?(?:e[+-]?\d+)?)"
    r"(?![a-wyzA-Z_\d^])"
)


# ---------------------------------------------------------------- the rounding rule


def agrees(quoted: str, value: float) -> bool:
    """True when ``quoted`` is ``value`` rounded to the digits ``quoted`` shows."""
    m = re.fullmatch(r"([+-]?[\d,]+)(?:\.(\d+))?(?:e([+-]?\d+))?", quoted)
    assert m, f"not a number: {quoted!r}"
    decimals = len(m.group(2) or "")
    exponent = int(m.group(3) or 0)
    half = 0.5 * 10.0 ** (exponent - decimals)
    q = float(quoted.replace(",", ""))
    return math.isfinite(value) and abs(q - value) <= half * (1 + 1e-9) + 1e-12


def test_agrees_is_the_stated_rounding():
    assert agrees("1.82", 1.8175) and agrees("1.82", 1.8249)
    assert not agrees("1.82", 1.8251) and not agrees("1.8", 1.86)
    assert agrees("71.8", 71.7686) and not agrees("72.8", 71.7686)
    assert agrees("2,893", 2893.4) and not agrees("2,893", 2894)
    assert agrees("8.07e+03", 8071.0) and not agrees("8.07e+03", 8090.0)
    assert agrees("-2.28", -2.284) and not agrees("+2.28", -2.284)
    assert agrees("4", 4) and not agrees("4", 5)


# ---------------------------------------------------------------- data


@functools.cache
def study(path: str) -> dict:
    return json.loads((ROOT / "studies" / path).read_text())


@functools.cache
def errors(path: str) -> dict:
    with np.load(ROOT / "studies" / path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def t2(g, o, path="table2/table2.json"):
    return study(path)["cells"][g][o]


def t2_mean(g, o, path="table2/table2.json"):
    return t2(g, o, path)["avg_tracking_error_m"]["mean"]


def paper(g, o):
    return t2(g, o)["paper_comparison"]["paper"]


def paired(g, a, b, path="table2/table2_errors.npz"):
    """Mean and normal 95% interval of the per-trial difference a - b."""
    z = errors(path)
    d = z[f"error_{g}_{a}"].mean(axis=1) - z[f"error_{g}_{b}"].mean(axis=1)
    half = Z95 * d.std(ddof=1) / math.sqrt(d.size)
    return [d.mean(), d.mean() - half, d.mean() + half]


def paper_z(g):
    """z of the paper's own IG - KF difference (its rows' standard errors)."""
    a, b = paper(g, "ig"), paper(g, "kf")
    return (a["mean"] - b["mean"]) / math.hypot(a["se"], b["se"])


def seeds():
    """Table 2's matched cells per seed (the main seed first) and their distribution."""
    return study("table2/table2.json")["paper_comparison"]["seeds"]


def seed_counts():
    return [e["matched"] for e in seeds()["per_seed"]]


def seed_range():
    per_seed = seeds()["per_seed"]
    return [per_seed[0]["seed"], per_seed[-1]["seed"]]


def seed_span():
    d = seeds()["distribution"]
    n = study("table2/table2.json")["paper_comparison"]["cells"]
    return [d["min"], d["max"], n, *seed_range(), d["median"]]


def ms(seconds):
    return 1e3 * seconds


def single_ms(g, o):
    return ms(t2(g, o)["single_decision_latency_s"]["median_s"])


def nees(g, o):
    return t2(g, o)["position_nees"]


def cells():
    return [(g, o) for g in GROUPS for o in ("ig", "kf")]


def span(values):
    return [min(values), max(values)]


def sens_curve(g, setting, o):
    return study("sensitivity/sensitivity.json")["curves"][g][setting][o]


def sens_at(g, setting, o, value):
    c = sens_curve(g, setting, o)
    i = [abs(v - value) < 1e-9 for v in c["values"]].index(True)
    return c["mean_error_m"][i]


def sens_nees_at(g, setting, o, value):
    c = sens_curve(g, setting, o)
    i = [abs(v - value) < 1e-9 for v in c["values"]].index(True)
    return c["mean_nees"][i]


def tornado(g, o, setting):
    rows = study("sensitivity/sensitivity.json")["tornado"][g][o]
    return next(r for r in rows if r["setting"] == setting)


def matches_per_setting_value():
    """Matched cells (of the 8) at each one-at-a-time setting value."""
    count: dict[tuple[str, float], int] = {}
    for g, curves in study("sensitivity/sensitivity.json")["curves"].items():
        for setting, per_objective in curves.items():
            for c in per_objective.values():
                for v, m in zip(c["values"], c["matched_paper"]):
                    count[(setting, v)] = count.get((setting, v), 0) + int(m)
    return count


def obj_row(g, o, f="cmkf"):
    rows = study("objectives/objectives.json")["rows"]
    return next(r for r in rows if (r["group"], r["objective"], r["filter"]) == (g, o, f))


def rmse_tail_mean(g, o, start=80):
    return float(np.mean(t2(g, o)["rmse_per_step_m"][start:]))


# ---------------------------------------------------------------- markdown


@functools.cache
def doc(name: str) -> str:
    return (ROOT / name).read_text()


@functools.cache
def flat(name: str) -> str:
    return " ".join(doc(name).split())


def template_regex(template: str) -> str:
    parts = " ".join(template.split()).split("{}")
    return NUM.join(re.escape(p) for p in parts)


def quoted_numbers(text: str, template: str) -> list[str]:
    found = re.findall(template_regex(template), text)
    assert found, f"no text matches {template!r}"
    assert len(set(found)) == 1, f"{template!r} quoted differently: {found}"
    first = found[0]
    return list(first) if isinstance(first, tuple) else [first]


def check_quote(name, template, values, text=None):
    """The numbers at the template's {} in doc ``name`` (or in ``text``) agree with values."""
    quoted = quoted_numbers(flat(name) if text is None else " ".join(text.split()), template)
    values = [float(v) for v in values]
    assert len(quoted) == len(values), (name, template, quoted, values)
    bad = [(q, v) for q, v in zip(quoted, values) if not agrees(q, v)]
    assert not bad, f"{name}: {template!r}: quoted vs data {bad}"


def table_rows(name: str, header_start: str) -> list[list[str]]:
    """The body rows of the markdown table whose header begins with header_start."""
    lines = doc(name).splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith(header_start)]
    assert len(starts) == 1, f"{name}: {len(starts)} tables start with {header_start!r}"
    rows = []
    for line in lines[starts[0] + 2 :]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


def numbers_in(cells_: list[str]) -> list[str]:
    return [n for c in cells_ for n in re.findall(NUM, c.replace("**", ""))]


def check_table(name, header_start, keys, expected, key_columns=2, columns=None):
    """Each row keyed by its first key_columns cells (first word of each) must give
    expected(key) for the numbers of the cells in ``columns`` (default: the rest)."""
    rows = table_rows(name, header_start)
    seen = []
    for cells_ in rows:
        key = tuple(c.split()[0].strip("`") for c in cells_[:key_columns])
        if key not in keys:
            continue
        seen.append(key)
        chosen = cells_[key_columns:] if columns is None else [cells_[i] for i in columns]
        quoted = numbers_in(chosen)
        values = [float(v) for v in expected(key)]
        assert len(quoted) == len(values), (name, key, quoted, values)
        bad = [(q, v) for q, v in zip(quoted, values) if not agrees(q, v)]
        assert not bad, f"{name}: row {key}: quoted vs data {bad}"
    assert sorted(seen) == sorted(keys), f"{name}: rows {sorted(set(keys) - set(seen))} missing"


def test_check_quote_catches_a_changed_number():
    """The checker itself: a quote off by one in its last digit, or missing, fails."""
    text = "ours agrees (1.82 against\n 1.31 m)"
    check_quote("x", "agrees ({} against {} m)", [1.8175, 1.305], text)
    with pytest.raises(AssertionError):
        check_quote("x", "agrees ({} against {} m)", [1.8175, 1.2949], text)
    with pytest.raises(AssertionError):
        check_quote("x", "disagrees ({} m)", [1.8], text)


def test_check_table_needs_every_row(tmp_path, monkeypatch):
    md = "| g | v |\n|---|---|\n| I | 1.5 |\n"
    monkeypatch.setitem(globals(), "doc", lambda name: md)
    check_table("x", "| g | v", [("I",)], lambda key: [1.5], key_columns=1)
    with pytest.raises(AssertionError):
        check_table("x", "| g | v", [("I",)], lambda key: [1.6], key_columns=1)
    with pytest.raises(AssertionError):
        check_table("x", "| g | v", [("I",), ("II",)], lambda key: [1.5], key_columns=1)


# ---------------------------------------------------------------- quotes

R = "docs/results.md"
README = "README.md"
SENS = "docs/sensitivity.md"
OBJ = "docs/objectives.md"
DEV = "docs/deviations.md"
PERF = "docs/performance.md"


def wall(path):
    return study(path)["wall_time_s"]


def t2_dt(o):
    return [ms(t2(g, o)["decision_time_s"]) for g in GROUPS]


def ratios(kind):
    return [study("table2/table2.json")["ratios"][g][kind] for g in GROUPS]


def paper_speed(kind):
    out = []
    for g, o in cells():
        c = t2(g, o)
        ours = (
            c["decision_time_s"]
            if kind == "batched"
            else c["single_decision_latency_s"]["median_s"]
        )
        out.append(c["paper"]["decision_time_s"]["mean"] / ours)
    return out


def noise_ratio(hi, lo, who):
    if who == "ours":
        return [t2_mean(hi, o) / t2_mean(lo, o) for o in ("ig", "kf")]
    return [paper(hi, o)["mean"] / paper(lo, o)["mean"] for o in ("ig", "kf")]


TIMING = "timing/timing.json"

QUOTES = [
    # docs/results.md
    (R, "studies/table2 # {} s", lambda: [wall("table2/table2.json")]),
    (
        R,
        "(N = {} trials, K = {} steps, seed {}, float64",
        lambda: [study("table2/table2.json")["settings"][k] for k in ("trials", "steps", "seed")],
    ),
    (
        R,
        "a shared {}-core x86_64 Linux VM with jax",
        lambda: [study("table2/table2.json")["machine"]["cpu_count"]],
    ),
    (
        R,
        "over its N K = {} decisions",
        lambda: [t2("I", "ig")["decisions"]],
    ),
    (
        R,
        "variance of {}-{} m^2/s^2 gives {}-{} m)",
        lambda: [4, 100] + span([sens_at("I", "p0_vel", "kf", v) for v in (4.0, 25.0, 100.0)]),
    ),
    (R, "studies/sweep # {} s", lambda: [wall("sweep/sweep.json")]),
    (R, "studies/sensitivity # {} s", lambda: [wall("sensitivity/sensitivity.json")]),
    (R, "studies/timing # {} s", lambda: [wall(TIMING)]),
    (R, "studies/objectives # {} s,", lambda: [wall("objectives/objectives.json")]),
    (R, "studies/bench # {} s", lambda: [wall("bench/bench.json")]),
    (
        R,
        "**{} of {} cells match** (I IG, I KF, II IG, IV IG)",
        lambda: [study("table2/table2.json")["paper_comparison"][k] for k in ("matched", "cells")],
    ),
    (
        R,
        "runs the same cells for {} further seeds (`--match-seeds`, the average tracking error "
        "only), and over seeds {}-{} the matched count is {}, {}, {}, {}, {}, {} ({} of {} for "
        "{} seeds, {} of {} for {}; min {}, median {}, max {};",
        lambda: (
            [study("table2/table2.json")["settings"]["match_seeds"], *seed_range()]
            + seed_counts()
            + [
                x
                for k, n in seeds()["distribution"]["counts"].items()
                for x in (int(k), study("table2/table2.json")["paper_comparison"]["cells"], n)
            ]
            + [seeds()["distribution"][k] for k in ("min", "median", "max")]
        ),
    ),
    (R, "count moves with the seed ({}-{} of {} over seeds {}-{}, median {})", seed_span),
    (
        R,
        "(II IG at z = {}, II KF at {}, IV KF at {})",
        lambda: [
            t2(g, o)["paper_comparison"]["z"] for g, o in (("II", "ig"), ("II", "kf"), ("IV", "kf"))
        ],
    ),
    (
        R,
        "group I matches the paper for both objectives ({} / {} m against {} / {} m)",
        lambda: [
            t2_mean("I", "ig"),
            t2_mean("I", "kf"),
            paper("I", "ig")["mean"],
            paper("I", "kf")["mean"],
        ],
    ),
    (
        R,
        "the paper's filter gives {} / {} in group I (IG / KF), {} / {} in group II, {} / {} "
        "in group III and {} / {} in group IV (medians {}-{} in groups II and IV)",
        lambda: (
            [nees(g, o)["mean"] for g, o in cells()]
            + span([nees(g, o)["median"] for g in ("II", "IV") for o in ("ig", "kf")])
        ),
    ),
    (
        R,
        "average is [{}, {}]); the paper's filter",
        lambda: nees("I", "ig")["band95_of_trial_average"],
    ),
    (
        R,
        "ours agrees ({} against {} m, paired difference IG - KF over the shared trials {} m, "
        "95% CI [{}, {}]; the paper's {} against {} m)",
        lambda: (
            [t2_mean("I", "ig"), t2_mean("I", "kf"), *paired("I", "ig", "kf")]
            + [paper("I", "ig")["mean"], paper("I", "kf")["mean"]]
        ),
    ),
    (
        R,
        "(I to II) multiplies the error by {} (IG) / {} (KF), the paper's by {} / {}",
        lambda: noise_ratio("II", "I", "ours") + noise_ratio("II", "I", "paper"),
    ),
    (
        R,
        "III to IV multiplies our error by {} (IG) / {} (KF), the paper's by {} / {}",
        lambda: noise_ratio("IV", "III", "ours") + noise_ratio("IV", "III", "paper"),
    ),
    (
        R,
        "over steps {}-{} the mean per-step RMSE is {} m for IG against {} m for KF",
        lambda: [80, 99, rmse_tail_mean("II", "ig"), rmse_tail_mean("II", "kf")],
    ),
    (
        R,
        "for both objectives ({} / {} m against {} / {} m). A smaller",
        lambda: [
            t2_mean("III", "ig"),
            t2_mean("III", "kf"),
            paper("III", "ig")["mean"],
            paper("III", "kf")["mean"],
        ],
    ),
    (
        R,
        "at `q_filter = {}` both cells match ({} / {} m), but it opens others (group IV at {}: {} / {} m",
        lambda: (
            [0.3, sens_at("III", "q_filter", "ig", 0.3), sens_at("III", "q_filter", "kf", 0.3), 0.3]
            + [sens_at("IV", "q_filter", o, 0.3) for o in ("ig", "kf")]
        ),
    ),
    (
        R,
        "Group II KF: {} m against {} ± {} m (z = {})",
        lambda: (
            [t2_mean("II", "kf"), paper("II", "kf")["mean"], paper("II", "kf")["se"]]
            + [t2("II", "kf")["paper_comparison"]["z"]]
        ),
    ),
    (
        R,
        "Group IV KF: {} m against {} ± {} m (z = {})",
        lambda: (
            [t2_mean("IV", "kf"), paper("IV", "kf")["mean"], paper("IV", "kf")["se"]]
            + [t2("IV", "kf")["paper_comparison"]["z"]]
        ),
    ),
    (
        R,
        "IG - KF (mean, 95% CI) is {} m [{}, {}] in group II, {} m [{}, {}] in group III and {} m [{}, {}] in group IV",
        lambda: paired("II", "ig", "kf") + paired("III", "ig", "kf") + paired("IV", "ig", "kf"),
    ),
    (
        R,
        "({} against {} m; its IG mean is pulled up by one {} m row, z = {} between its own two cells)",
        lambda: (
            [paper("II", "kf")["mean"], paper("II", "ig")["mean"]]
            + [max(t2("II", "ig")["paper"]["avg_tracking_error_m"]["rows"]), paper_z("II")]
        ),
    ),
    (
        R,
        "{} against {} m in group III (z = {}) and {} against {} m in group IV (z = {})",
        lambda: (
            [paper("III", "ig")["mean"], paper("III", "kf")["mean"], paper_z("III")]
            + [paper("IV", "ig")["mean"], paper("IV", "kf")["mean"], paper_z("IV")]
        ),
    ),
    (
        R,
        "(8 x 200 trials x 100 steps) took {} s of wall time",
        lambda: [wall("table2/table2.json")],
    ),
    (
        R,
        "*Single* is the median of {} warm calls",
        lambda: [study("table2/table2.json")["settings"]["latency"]["calls"]],
    ),
    (
        R,
        "decision-time ratio ({}-{} per group)",
        lambda: span([study("table2/table2.json")["ratios"][g]["paper"] for g in GROUPS]),
    ),
    (
        R,
        "the IG/KF ratio there is **{} ± {}** (mean ± sd over {} repeats, range {}-{}), the product of "
        "the cost of one evaluation ({}:",
        lambda: (
            [study(TIMING)["ratio_ig_over_kf"]["sequential"][k] for k in ("mean", "sd")]
            + [len(study(TIMING)["ratio_ig_over_kf"]["sequential"]["values"])]
            + [study(TIMING)["ratio_ig_over_kf"]["sequential"][k] for k in ("min", "max")]
            + [study(TIMING)["ratio_ig_over_kf"]["evaluation_cost"]]
        ),
    ),
    (
        R,
        "the number of evaluations per decision ({})",
        lambda: [study(TIMING)["ratio_ig_over_kf"]["evaluations_per_decision"]],
    ),
    (
        R,
        "the same {} closed-loop problems",
        lambda: [len(study(TIMING)["problems_used"])],
    ),
    (
        R,
        "the ratio there is {} ± {} for single decisions in the timing study, and in the Table 2 run "
        "{}-{} for single decisions and {}-{} batched (per group; the paper's own ratios are {}-{})",
        lambda: (
            [study(TIMING)["ratio_ig_over_kf"]["jax_single_decision"][k] for k in ("mean", "sd")]
            + span(ratios("single_decision"))
            + span(ratios("amortised"))
            + span(ratios("paper"))
        ),
    ),
    (
        R,
        "a batched decision here is {}-{} times faster than the paper's, a single warm decision {}-{} times",
        lambda: span(paper_speed("batched")) + span(paper_speed("single")),
    ),
    (
        R,
        "(by {}% in group I and {}% in group IV) and than `kf` in groups II and IV, at {}-{} times `ig`'s decision time",
        lambda: (
            [
                100 * (1 - obj_row(g, "ig-4x4")["mean_error_m"] / obj_row(g, "ig")["mean_error_m"])
                for g in ("I", "IV")
            ]
            + span(
                [
                    obj_row(g, "ig-4x4")["decision_time_s"] / obj_row(g, "ig")["decision_time_s"]
                    for g in GROUPS
                ]
            )
        ),
    ),
    (
        R,
        "closer to the paper's {} m ({} m)",
        lambda: [paper("III", "ig")["mean"], obj_row("III", "ig-4x4")["mean_error_m"]],
    ),
    (
        R,
        "so its `ig` and `kf` cells differ from Table 2's above by up to {} m",
        lambda: [max(abs(obj_row(g, o)["mean_error_m"] - t2_mean(g, o)) for g, o in cells())],
    ),
    (
        R,
        "matches more than {} of the 8 cells ([sensitivity.md](sensitivity.md)). The gaps",
        lambda: [max(matches_per_setting_value().values())],
    ),
    # README.md headline table
    *[
        (
            README,
            f"| {label} | {{}} / {{}} | {{}} ± {{}} / {{}} ± {{}} |",
            (
                lambda g=g: (
                    [t2_mean(g, "ig"), t2_mean(g, "kf")]
                    + [paper(g, o)[k] for o in ("ig", "kf") for k in ("mean", "se")]
                )
            ),
        )
        for g, label in (
            ("I", "group I tracking error, IG / KF [m]"),
            ("II", "group II, IG / KF [m]"),
            ("III", "group III, IG / KF [m]"),
            ("IV", "group IV, IG / KF [m]"),
        )
    ],
    (
        README,
        "| cells within two combined standard errors of the paper (seed {}) | {} of {} |",
        lambda: (
            [study("table2/table2.json")["settings"]["seed"]]
            + [study("table2/table2.json")["paper_comparison"][k] for k in ("matched", "cells")]
        ),
    ),
    (
        README,
        "| filter's mean position NEES (consistent: {}), groups I / II / III / IV | {}-{} / {}-{} / {}-{} / {}-{} |",
        lambda: [2] + [x for g in GROUPS for x in span([nees(g, o)["mean"] for o in ("ig", "kf")])],
    ),
    (
        README,
        "| decision time, IG (batched / single) | {}-{} ms / {}-{} ms | {}-{} ms (MATLAB) |",
        lambda: (
            span(t2_dt("ig"))
            + span([single_ms(g, "ig") for g in GROUPS])
            + span([ms(t2(g, "ig")["paper"]["decision_time_s"]["mean"]) for g in GROUPS])
        ),
    ),
    (
        README,
        "| IG/KF decision-time ratio: sequential SLSQP like the paper's / JAX single / JAX batched "
        "| {} ± {} / {}-{} / {}-{} | {}-{} |",
        lambda: (
            [study(TIMING)["ratio_ig_over_kf"]["sequential"][k] for k in ("mean", "sd")]
            + span(ratios("single_decision"))
            + span(ratios("amortised"))
            + span(ratios("paper"))
        ),
    ),
    (
        README,
        "| whole Table 2 (8 x 200 trials x 100 steps, compilation included) | {} s |",
        lambda: [wall("table2/table2.json")],
    ),
    (
        README,
        "The matched-cell count is fragile ({}-{} of {} over seeds {}-{}, median {})",
        seed_span,
    ),
    (
        README,
        "three cells lie near the threshold (z = {}, {}, {})",
        lambda: [
            t2(g, o)["paper_comparison"]["z"] for g, o in (("II", "ig"), ("II", "kf"), ("IV", "kf"))
        ],
    ),
    (
        README,
        "the committed run took {} s on a 2-core CPU",
        lambda: [wall("table2/table2.json")],
    ),
    (
        README,
        "no single value of any one setting matches more than {} of the 8 cells",
        lambda: [max(matches_per_setting_value().values())],
    ),
]


def test_the_cells_that_change_with_the_seed_are_the_ones_named():
    """results.md: over the seeds only II KF and IV KF change their matched flag, and
    the main seed's entry is its table's count."""
    per_seed = seeds()["per_seed"]
    main = study("table2/table2.json")["paper_comparison"]
    assert per_seed[0]["seed"] == study("table2/table2.json")["settings"]["seed"]
    assert per_seed[0]["matched"] == main["matched"]
    flags = {
        (g, o): {e["by_cell"][g][o]["paper_comparison"]["matched"] for e in per_seed}
        for g, o in cells()
    }
    assert sorted(k for k, v in flags.items() if len(v) > 1) == [("II", "kf"), ("IV", "kf")]
    assert "The cells that change are II KF and IV KF;" in flat(R)
    z = [e["by_cell"]["II"]["ig"]["paper_comparison"]["z"] for e in per_seed]
    check_quote(R, "II IG stays at z = {} to {} and matches in every seed", span(z))


@pytest.mark.parametrize(
    "name,template,values",
    QUOTES,
    ids=[f"{Path(q[0]).stem}:{' '.join(q[1].split())[:48]}" for q in QUOTES],
)
def test_quoted_number_agrees_with_the_data(name, template, values):
    check_quote(name, template, values())


# ---------------------------------------------------------------- tables


def test_results_names_the_jax_version_of_the_runs():
    version = study("table2/table2.json")["machine"]["jax_version"]
    assert f"Linux VM with jax {version} on the CPU" in flat(R)


def test_results_table2_error_table():
    def expected(key):
        roman, obj = key
        c = t2(roman, obj.lower())
        pc = c["paper_comparison"]
        a = c["avg_tracking_error_m"]
        return [
            a["mean"],
            a["ci95_low"],
            a["ci95_high"],
            pc["ours"]["mean"],
            pc["ours"]["se"],
            pc["paper"]["mean"],
            pc["paper"]["se"],
            pc["z"],
            pc["ours"]["sd"],
            pc["paper"]["sd"],
        ]

    check_table(
        R,
        "| group | objective | ours [m], mean [95% CI]",
        [(g, o.upper()) for g, o in cells()],
        expected,
    )
    # the matched column
    for cells_ in table_rows(R, "| group | objective | ours [m], mean [95% CI]"):
        g, o = cells_[0].split()[0], cells_[1].lower()
        assert (cells_[6] == "yes") == t2(g, o)["paper_comparison"]["matched"], cells_


def test_results_decision_time_table():
    def expected(key):
        c = t2(key[0], key[1].lower())
        p = c["paper"]["decision_time_s"]
        return [ms(c["decision_time_s"]), single_ms(key[0], key[1].lower())] + [
            ms(p[k]) for k in ("mean", "min", "max")
        ]

    check_table(
        R,
        "| group | objective | ours, batched [ms per decision]",
        [(g, o.upper()) for g, o in cells()],
        expected,
    )


def test_results_horizon_table():
    sweep = study("sweep/sweep.json")["groups"]

    def expected(key):
        h = int(key[0])
        a, b = (next(x for x in sweep[g]["horizons"] if x["horizon"] == h) for g in ("I", "III"))
        return [h, a["avg_tracking_error_m"]["mean"], b["avg_tracking_error_m"]["mean"]] + [
            ms(a["decision_time_s"]),
            ms(b["decision_time_s"]),
        ]

    check_table(
        R,
        "| H | group I avg error [m]",
        [(str(h),) for h in range(1, 11)],
        expected,
        key_columns=1,
        columns=[0, 1, 2, 3],
    )


def test_results_horizon_prose():
    sweep = study("sweep/sweep.json")["groups"]
    h1 = {g: next(x for x in sweep[g]["horizons"] if x["horizon"] == 1) for g in ("I", "III")}
    check_quote(
        R,
        "(final-step RMSE {} m in group I, {} m in group III)",
        [h1["I"]["final_rmse_m"], h1["III"]["final_rmse_m"]],
    )


def test_results_ig4x4_table():
    def expected(key):
        g = key[0]
        ig_, ig4, kf = (obj_row(g, o) for o in ("ig", "ig-4x4", "kf"))
        return [
            ig_["mean_error_m"],
            ig_["ci95_low_m"],
            ig_["ci95_high_m"],
            ig4["mean_error_m"],
            ig4["ci95_low_m"],
            ig4["ci95_high_m"],
            kf["mean_error_m"],
            paper(g, "ig")["mean"],
            paper(g, "kf")["mean"],
            ms(ig_["decision_time_s"]),
            ms(ig4["decision_time_s"]),
        ]

    check_table(
        R, "| group | ig [m] (95% CI) | ig-4x4", [(g,) for g in GROUPS], expected, key_columns=1
    )


# ---------------------------------------------------------------- docs/sensitivity.md

SJ = "sensitivity/sensitivity.json"


def sens_default(g, o):
    """The study's default point (the p0_pos curve at its default, 1)."""
    return sens_at(g, "p0_pos", o, 1.0)


def sens_matched_default(g, o):
    c = sens_curve(g, "p0_pos", o)
    return c["matched_paper"][c["values"].index(1.0)]


def sens_swept(field):
    return next(x for x in study(SJ)["settings"]["swept"] if x["field"] == field)


def sens_swings(settings, groups):
    return [
        tornado(g, o, s)["swing_m"]
        for g in groups
        for o in ("ig", "kf")
        for s in settings
        if s in sens_curve_names(g)
    ]


def sens_curve_names(g):
    return list(study(SJ)["curves"][g])


BANK = sens_swept("bank_max")["values"]

SENS_QUOTES = [
    (
        "(8 settings, {} grid points, 2 objectives, {} million decisions) took {} s",
        lambda: [
            sum(len(x["values"]) * len(x["groups"]) for x in study(SJ)["settings"]["swept"]),
            sum(c["decisions"] for s in study(SJ)["calls"] for c in s["calls"]) / 1e6,
            wall(SJ),
        ],
    ),
    (
        "an exact Hessian every {} steps",
        lambda: [study(SJ)["settings"]["planner"]["hessian_every"]],
    ),
    (
        "differ from [`studies/table2`](../studies/table2/table2.md) by up to {} m (group IV IG: {} m here, {} m there)",
        lambda: (
            [max(abs(sens_default(g, o) - t2_mean(g, o)) for g, o in cells())]
            + [sens_default("IV", "ig"), t2_mean("IV", "ig")]
        ),
    ),
    (
        "the group I error falls from {} to {} m (IG) and from {} to {} m (KF)",
        lambda: [sens_at("I", "bank_max", o, v) for o in ("ig", "kf") for v in (BANK[0], BANK[-1])],
    ),
    (
        "pi/6 loses the target ({}-{} m average error",
        lambda: span(
            [
                sens_at(g, "bank_max", o, v)
                for g in ("II", "IV")
                for o in ("ig", "kf")
                for v in BANK[:2]
            ]
        ),
    ),
    (
        "(a swing of {} m at most, group IV IG)",
        lambda: [max(tornado(g, o, "accel_max")["swing_m"] for g, o in cells())],
    ),
    (
        "Group III's cells are the ones we miss by the most ({} / {} m against the paper's {} / {} m)",
        lambda: [
            sens_default("III", "ig"),
            sens_default("III", "kf"),
            paper("III", "ig")["mean"],
            paper("III", "kf")["mean"],
        ],
    ),
    (
        "At `q_filter = 0.3` both group III cells match the paper ({} / {} m)",
        lambda: [sens_at("III", "q_filter", o, 0.3) for o in ("ig", "kf")],
    ),
    (
        "`q_filter = 0.3` gives {} / {} m against the paper's {} / {} m (mean NEES {} / {})",
        lambda: (
            [sens_at("IV", "q_filter", o, 0.3) for o in ("ig", "kf")]
            + [paper("IV", o)["mean"] for o in ("ig", "kf")]
            + [sens_nees_at("IV", "q_filter", o, 0.3) for o in ("ig", "kf")]
        ),
    ),
    (
        "III-to-IV ratio ({} / {})",
        lambda: noise_ratio("IV", "III", "paper"),
    ),
    (
        "at `q_filter = 1` the group IV error is {} / {} m against {} / {} m at 5, while group III changes "
        "little ({} / {} m against {} / {} m, position NEES {} / {} against {} / {})",
        lambda: (
            [sens_at("IV", "q_filter", o, v) for v in (1.0, 5.0) for o in ("ig", "kf")]
            + [sens_at("III", "q_filter", o, v) for v in (1.0, 5.0) for o in ("ig", "kf")]
            + [sens_nees_at("III", "q_filter", o, v) for v in (1.0, 5.0) for o in ("ig", "kf")]
        ),
    ),
    (
        "With `P0 = I` (the default) group I matches the paper for both objectives ({} / {} m against {} / {} m)",
        lambda: (
            [sens_default("I", o) for o in ("ig", "kf")]
            + [paper("I", o)["mean"] for o in ("ig", "kf")]
        ),
    ),
    (
        "moves group I KF to {}-{} m (no longer a match), and {}-{} m^2/s^2 move group IV KF from {} to {}-{} m, "
        "while the IG cells change by at most {} m",
        lambda: (
            span([sens_at("I", "p0_vel", "kf", v) for v in (4.0, 25.0, 100.0)])
            + [25, 100, sens_default("IV", "kf")]
            + span([sens_at("IV", "p0_vel", "kf", v) for v in (25.0, 100.0)])
            + [max(tornado(g, "ig", "p0_vel")["swing_m"] for g in GROUPS)]
        ),
    ),
    (
        "The position block moves no cell by more than {} m (group IV KF, {}-{} m); at 10 or 100 m^2 it brings "
        "group IV KF within the paper's uncertainty ({} / {} m against {} ± {} m), and it moves group II KF "
        "({}-{} m) without a match",
        lambda: (
            [max(tornado(g, o, "p0_pos")["swing_m"] for g, o in cells())]
            + [tornado("IV", "kf", "p0_pos")[k] for k in ("min_m", "max_m")]
            + [sens_at("IV", "p0_pos", "kf", v) for v in (10.0, 100.0)]
            + [paper("IV", "kf")["mean"], paper("IV", "kf")["se"]]
            + [tornado("II", "kf", "p0_pos")[k] for k in ("min_m", "max_m")]
        ),
    ),
    (
        "Ours is {} m, the paper's {} +- {} m",
        lambda: [sens_default("II", "kf"), paper("II", "kf")["mean"], paper("II", "kf")["se"]],
    ),
    (
        "takes group II IG from {} to {} m, out of its match",
        lambda: [sens_default("II", "ig"), sens_at("II", "q_filter", "ig", 0.3)],
    ),
    (
        "the high-noise groups by {}-{} m (swings; group IV's clockwise circle gives {} / {} m instead of {} / {} m); "
        "the low-noise groups move by less than {} m",
        lambda: (
            span(sens_swings(("uav_heading", "circle_direction"), ("II", "IV")))
            + [sens_at("IV", "circle_direction", o, v) for v in (-1.0, 1.0) for o in ("ig", "kf")]
            + [0.45]
        ),
    ),
    (
        "no single value of any one setting matches more than {} of the 8 cells (`q_filter = 0.3`, `p0_pos` 10 or "
        "100, `p0_vel = 4`; the defaults match {})",
        lambda: [
            max(matches_per_setting_value().values()),
            matches_per_setting_value()[("p0_pos", 1.0)],
        ],
    ),
]


@pytest.mark.parametrize(
    "template,values", SENS_QUOTES, ids=[" ".join(q[0].split())[:48] for q in SENS_QUOTES]
)
def test_sensitivity_quote_agrees_with_the_data(template, values):
    check_quote(SENS, template, values())


def test_sensitivity_claims_without_a_number():
    """The claims of sensitivity.md that are sets or bounds rather than quoted numbers."""
    assert max(sens_swings(("uav_heading", "circle_direction"), ("I", "III"))) < 0.45
    assert tornado("II", "kf", "p0_pos")["matching_values"] == []
    best = max(matches_per_setting_value().values())
    at_best = {k for k, v in matches_per_setting_value().items() if v == best}
    assert at_best == {("q_filter", 0.3), ("p0_pos", 10.0), ("p0_pos", 100.0), ("p0_vel", 4.0)}
    # the default pi/4 is the only bank bound with any matched cell, and those are I IG, I KF, II IG, IV IG
    matched = {(g, o) for g, o in cells() if sens_curve(g, "bank_max", o)["matched_paper"][2]}
    assert matched == {("I", "ig"), ("I", "kf"), ("II", "ig"), ("IV", "ig")}
    for g, o in cells():
        flags = sens_curve(g, "bank_max", o)["matched_paper"]
        assert not any(f for i, f in enumerate(flags) if i != 2)
    assert tornado("IV", "ig", "q_filter")["matching_values"] == [5.0, 10.0, 20.0]
    assert tornado("IV", "kf", "q_filter")["matching_values"] == [2.0]
    assert tornado("III", "ig", "q_filter")["matching_values"] == [0.3]
    assert tornado("III", "kf", "q_filter")["matching_values"] == [0.3]
    # the only setting that brings group III in: nothing but q_filter matches there
    for o in ("ig", "kf"):
        for r in study(SJ)["tornado"]["III"][o]:
            assert r["matching_values"] == ([0.3] if r["setting"] == "q_filter" else []), r


def test_sensitivity_tornado_table():
    """Each rank: the setting and its swing, IG / KF (the KF name left out when equal)."""
    rows = table_rows(SENS, "| rank | group I |")
    assert [int(r[0]) for r in rows] == list(range(1, 8))
    for r in rows:
        rank = int(r[0])
        for g, cell in zip(GROUPS, r[1:]):
            m = re.fullmatch(r"(\w+) ([\d.]+) / (?:(\w+) )?([\d.]+)", cell)
            assert m, cell
            ig_, kf_ = (study(SJ)["tornado"][g][o][rank - 1] for o in ("ig", "kf"))
            assert m.group(1) == ig_["setting"] and (m.group(3) or m.group(1)) == kf_["setting"], (
                g,
                rank,
                cell,
            )
            assert agrees(m.group(2), ig_["swing_m"]) and agrees(m.group(4), kf_["swing_m"]), (
                g,
                rank,
                cell,
            )


def test_sensitivity_gap_table():
    """Ours at the study's defaults vs the paper, matched, and the matching values listed."""
    rows = table_rows(SENS, "| cell | ours at the defaults vs paper [m]")
    assert len(rows) == 8
    for r in rows:
        g, o = r[0].split()
        o = o.lower()
        a, b = numbers_in([r[1]])
        assert agrees(a, sens_default(g, o)) and agrees(b, paper(g, o)["mean"]), r
        assert (r[2] == "yes") == sens_matched_default(g, o), r
        if r[2] == "no":
            listed = {x.split()[0] for x in r[3].split(", ")}
            wanted = {
                s["setting"].replace("uav_heading", "heading")
                for s in study(SJ)["tornado"][g][o]
                if s["matching_values"]
            }
            assert listed == wanted, (r, wanted)


# ---------------------------------------------------------------- docs/objectives.md

OJ = "objectives/objectives.json"
OBJECTIVES = ("ig", "ig-4x4", "ig-logdet", "kf", "pcrlb")
OBJ_ERR = "objectives/cmkf/table2_errors.npz"


def test_objectives_study_table():
    def expected(key):
        g, o = key
        c, e = obj_row(g, o, "cmkf"), obj_row(g, o, "ekf")
        out = []
        for r in (c, e):
            out += [
                r["mean_error_m"],
                r["ci95_low_m"],
                r["ci95_high_m"],
                r["mean_nees"],
                r["median_nees"],
            ]
        return out + [ms(c["decision_time_s"]), ms(c["single_decision_s"])]

    keys = [(g, o) for g in GROUPS for o in OBJECTIVES]
    check_table(OBJ, "| group | objective | cmkf: error [m] (95% CI)", keys, expected)


OBJ_QUOTES = [
    ("292 s for all {} cells", lambda: [len(study(OJ)["rows"])]),
    (
        "steps, H = 6, seed 0, with the paper's filter (`cmkf`) and the radar-aware EKF (`ekf`); {} s",
        lambda: [wall(OJ)],
    ),
    ("the 95% band of a 200-trial average is [{}, {}]", lambda: obj_row("I", "ig")["nees_band95"]),
    (
        "polish ({} exact Newton steps)",
        lambda: [study(OJ)["settings"]["planner"]["newton_iterations"]],
    ),
    (
        "differ from [`studies/table2`](../studies/table2/table2.md) by up to {} m.",
        lambda: [max(abs(obj_row(g, o)["mean_error_m"] - t2_mean(g, o)) for g, o in cells())],
    ),
    (
        "the most accurate objective in groups II ({} m against {} / {} m) and IV ({} m against {} / {} m), "
        "equal to `kf` in group I ({} m), {}% behind it in group III ({} against {} m), but at {}-{} times",
        lambda: (
            [obj_row(g, o)["mean_error_m"] for g in ("II", "IV") for o in ("ig-4x4", "ig", "kf")]
            + [obj_row("I", "ig-4x4")["mean_error_m"]]
            + [
                100
                * (
                    obj_row("III", "ig-4x4")["mean_error_m"] / obj_row("III", "kf")["mean_error_m"]
                    - 1
                )
            ]
            + [obj_row("III", o)["mean_error_m"] for o in ("ig-4x4", "kf")]
            + span(
                [
                    obj_row(g, "ig-4x4")["decision_time_s"] / obj_row(g, "ig")["decision_time_s"]
                    for g in GROUPS
                ]
            )
        ),
    ),
    (
        "`ig-4x4` minus `kf` is {} m [{}, {}] in group I (a tie), {} m [{}, {}] in group II and {} m [{}, {}] in group IV",
        lambda: [x for g in ("I", "II", "IV") for x in paired(g, "ig-4x4", "kf", OBJ_ERR)],
    ),
    (
        "`ig-logdet` has the shortest single decision ({}-{} ms); in group IV it is more accurate than `ig` "
        "({} against {} m) and ties with `kf` ({} m; paired difference {} m [{}, {}])",
        lambda: (
            span([ms(obj_row(g, "ig-logdet")["single_decision_s"]) for g in GROUPS])
            + [obj_row("IV", o)["mean_error_m"] for o in ("ig-logdet", "ig", "kf")]
            + paired("IV", "ig-logdet", "kf", OBJ_ERR)
        ),
    ),
    (
        "`pcrlb` is as accurate as `kf` within {}% and {}-{} times slower in batched decisions",
        lambda: (
            [
                100
                * max(
                    obj_row(g, "pcrlb")["mean_error_m"] / obj_row(g, "kf")["mean_error_m"] - 1
                    for g in GROUPS
                )
            ]
            + span(
                [
                    obj_row(g, "pcrlb")["decision_time_s"] / obj_row(g, "kf")["decision_time_s"]
                    for g in GROUPS
                ]
            )
        ),
    ),
    (
        "`cmkf` is overconfident everywhere ({} / {} / {} / {})",
        lambda: [obj_row(g, "ig")["mean_nees"] for g in GROUPS],
    ),
    (
        "inside the band in group III only ({} / {}); in groups I ({} / {}) and II ({} / {}) it is below the band, "
        "a conservative filter whose covariance overstates the error, and in group IV it is far above it ({} / {})",
        lambda: [
            obj_row(g, o, "ekf")["mean_nees"]
            for g in ("III", "I", "II", "IV")
            for o in ("kf", "pcrlb")
        ],
    ),
    (
        "group II {} / {} m against {} m (`kf` with `cmkf`), group IV {} m (`kf`) and {} m (`pcrlb`) against {} m",
        lambda: (
            [obj_row("II", o, "ekf")["mean_error_m"] for o in ("kf", "pcrlb")]
            + [obj_row("II", "kf")["mean_error_m"]]
            + [obj_row("IV", o, "ekf")["mean_error_m"] for o in ("kf", "pcrlb")]
            + [obj_row("IV", "kf")["mean_error_m"]]
        ),
    ),
]


@pytest.mark.parametrize(
    "template,values", OBJ_QUOTES, ids=[" ".join(q[0].split())[:48] for q in OBJ_QUOTES]
)
def test_objectives_quote_agrees_with_the_data(template, values):
    check_quote(OBJ, template, values())


def test_objectives_claims_without_a_number():
    """In band / below band / shortest: the sets the prose of objectives.md names."""
    lo, hi = obj_row("I", "ig")["nees_band95"]
    for o in ("kf", "pcrlb"):
        assert obj_row("III", o, "ekf")["nees_mean_in_band"]
        for g in ("I", "II"):
            assert obj_row(g, o, "ekf")["mean_nees"] < lo
        assert obj_row("IV", o, "ekf")["mean_nees"] > hi
    assert all(obj_row(g, "ig")["mean_nees"] > hi for g in GROUPS)
    for g in GROUPS:
        single = {o: obj_row(g, o)["single_decision_s"] for o in OBJECTIVES}
        assert min(single, key=single.get) == "ig-logdet", g
    assert study(OJ)["targets"]["objective"]["met_by"] == []
    assert study(OJ)["targets"]["filter"]["met_by"] == []


# ---------------------------------------------------------------- docs/deviations.md

DEV_QUOTES = [
    (
        "at $q = 1$ the group IV filter lags and the average error is {} m (IG) / {} m (KF) against {} / {} m at $q = 5$",
        lambda: [sens_at("IV", "q_filter", o, v) for v in (1.0, 5.0) for o in ("ig", "kf")],
    ),
    (
        "at $q = 1$ it gives {} / {} m against {} / {} m at $q = 5$ (position NEES {} / {} against {} / {})",
        lambda: (
            [sens_at("III", "q_filter", o, v) for v in (1.0, 5.0) for o in ("ig", "kf")]
            + [sens_nees_at("III", "q_filter", o, v) for v in (1.0, 5.0) for o in ("ig", "kf")]
        ),
    ),
    (
        "$q = 0.3$ matches both group III cells ({} / {} m, the paper's {} / {}) but takes group IV to {} / {} m",
        lambda: (
            [sens_at("III", "q_filter", o, 0.3) for o in ("ig", "kf")]
            + [paper("III", o)["mean"] for o in ("ig", "kf")]
            + [sens_at("IV", "q_filter", o, 0.3) for o in ("ig", "kf")]
        ),
    ),
    (
        "group I under KF comes to {} m, like the paper's {} m",
        lambda: [t2_mean("I", "kf"), paper("I", "kf")["mean"]],
    ),
    (
        "the position block moves group I by at most {} m (elsewhere by up to {} m, group IV KF;",
        lambda: (
            [max(tornado("I", o, "p0_pos")["swing_m"] for o in ("ig", "kf"))]
            + [max(tornado(g, o, "p0_pos")["swing_m"] for g, o in cells())]
        ),
    ),
]


@pytest.mark.parametrize(
    "template,values", DEV_QUOTES, ids=[" ".join(q[0].split())[:48] for q in DEV_QUOTES]
)
def test_deviations_quote_agrees_with_the_data(template, values):
    check_quote(DEV, template, values())


# ---------------------------------------------------------------- docs/performance.md

BJ = "bench/bench.json"
V01 = "table2_v0.1/table2.json"


def bench(*keys):
    x = study(BJ)
    for k in keys:
        x = x[k]
    return x


def test_performance_default_vs_v01_table():
    def expected(key):
        g, o = key
        out = []
        for path in ("table2/table2.json", V01):
            a = t2(g, o, path)["avg_tracking_error_m"]
            out += [a["mean"], a["ci95_low"], a["ci95_high"]]
        return out

    check_table(PERF, "| group | objective | default planner [m] (95% CI)", cells(), expected)
    # "Every mean of the default lies inside the v0.1 interval"
    for g, o in cells():
        a, b = t2(g, o)["avg_tracking_error_m"], t2(g, o, V01)["avg_tracking_error_m"]
        assert b["ci95_low"] <= a["mean"] <= b["ci95_high"], (g, o)


def share(o, who):
    return 100 * bench("versus_baseline", o, who, "share_within_1pct")


PERF_QUOTES = [
    (
        "runtime thread ({} s and {} s, their JSONs'",
        lambda: [wall("table2/table2.json"), wall(V01)],
    ),
    ("## This release, measured (`studies/bench`, full mode, {} s)", lambda: [wall(BJ)]),
    (
        "It ran at load average {}-{} on the 2-core",
        lambda: span(
            bench("machine", "load_average_at_start")[:1] + bench("machine", "load_average")[:1]
        ),
    ),
    (
        "`v0.1` made {} IG decisions/s, against 6,354",
        lambda: [bench("versus_baseline", "ig", "v0.1", "decisions_per_s")],
    ),
    (
        "| default vs `v0.1`, same process, alternating runs: decisions/s (section 0) | **{}** vs {} | **{}** vs {} |",
        lambda: [
            bench("versus_baseline", o, w, "decisions_per_s")
            for o in ("ig", "kf")
            for w in ("default", "v0.1")
        ],
    ),
    (
        "| default vs `v0.1`: wall / CPU-time ratio (section 0) | **{}x / {}x** | **{}x / {}x** |",
        lambda: [
            bench("versus_baseline", o, k)
            for o in ("ig", "kf")
            for k in ("speedup_wall", "speedup_cpu")
        ],
    ),
    (
        "| batched engine, {} x {}, group I, decisions/s (section 1, one warm run) | {} | {} |",
        lambda: (
            [bench("sizes", "trials"), bench("sizes", "steps")]
            + [bench("engine", o, "decisions_per_s") for o in ("ig", "kf")]
        ),
    ),
    (
        "| within 1% of SLSQP on {} closed-loop problems: default / `v0.1` | **{}% / {}%** | {}% / {}% |",
        lambda: (
            [bench("sizes", "reference_problems")]
            + [share(o, w) for o in ("ig", "kf") for w in ("default", "v0.1")]
        ),
    ),
    (
        "| single warm decision, median | {} ms | {} ms |",
        lambda: [ms(bench("latency", o, "median_s")) for o in ("ig", "kf")],
    ),
    (
        "| JAX vs SciPy SLSQP on the same problems | {}x, mean J {} vs {} | {}x, equal mean J |",
        lambda: [
            bench("reference", "ig", "speed_ratio"),
            bench("reference", "ig", "jax", "mean_value"),
            bench("reference", "ig", "scipy", "mean_value"),
            bench("reference", "kf", "speed_ratio"),
        ],
    ),
    (
        "Its IG run, {}, came at a slow moment: the same program made {} decisions/s as the median of section 0's five",
        lambda: [
            bench("engine", "ig", "decisions_per_s"),
            bench("versus_baseline", "ig", "default", "decisions_per_s"),
        ],
    ),
    (
        "The IG ratio target of 2.3x: {}x in wall time and in CPU time",
        lambda: [bench("versus_baseline", "ig", "speedup_wall")],
    ),
    (
        "(section 0, one device): {} and {},",
        lambda: [bench("versus_baseline", o, "default", "decisions_per_s") for o in ("ig", "kf")],
    ),
    (
        "an equal share within 1% on the bench's {} problems ({} and {}, {} and {})",
        lambda: (
            [bench("sizes", "reference_problems")]
            + [share(o, w) for o in ("ig", "kf") for w in ("default", "v0.1")]
        ),
    ),
    (
        "The slowest compilation is {} s (target 15 s; the IG closed loop itself {} s). The trial exponent is {} and "
        "the horizon exponent {}",
        lambda: [
            max(bench("engine", o, "compile_time_s") for o in ("ig", "kf")),
            bench("engine", "ig", "compile_time_s"),
            bench("scaling", "trials", "exponent"),
            bench("scaling", "horizon", "exponent"),
        ],
    ),
]


@pytest.mark.parametrize(
    "template,values", PERF_QUOTES, ids=[" ".join(q[0].split())[:48] for q in PERF_QUOTES]
)
def test_performance_quote_agrees_with_the_data(template, values):
    check_quote(PERF, template, values())


def test_performance_targets_as_the_bench_records_them():
    """ "What is met" / "What is not met" name the bench's own verdicts."""
    met = {t["key"]: t["met"] for t in bench("targets")}
    assert met["speedup_vs_baseline"] and met["default_decisions_per_s"]
    assert not met["compile_time"] and not met["scaling_exponents"]
    assert len(bench("versus_baseline", "ig", "default", "wall_s")) == 5  # "section 0's five runs"


# ---------------------------------------------------------------- docs/multitarget.md


def test_multitarget_tables_are_the_committed_study():
    """docs/multitarget.md's tables are generated from studies/multitarget's JSON
    (``multitarget_study.doc_tables``): the block in the docs must be that text."""
    from igtrack_jax.app.multitarget_study import DOC_BEGIN, DOC_END, doc_tables

    text = doc("docs/multitarget.md")
    assert text.count(DOC_BEGIN) == 1 and text.count(DOC_END) == 1
    block = text[text.index(DOC_BEGIN) : text.index(DOC_END) + len(DOC_END)]
    assert block == doc_tables(study("multitarget/multitarget.json"))


MT = "docs/multitarget.md"


def mt_study(*keys):
    x = study("multitarget/multitarget.json")
    for k in keys:
        x = x[k]
    return x


MT_QUOTES = [
    (
        "It took {} s on the 2-core CPU, with other work beside it ({} s of it compiling",
        lambda: [mt_study("wall_time_s"), mt_study("compile_time_s")],
    ),
    ("The clutter cap ({} slots) was never hit", lambda: [mt_study("settings", "max_clutter")]),
]


@pytest.mark.parametrize("template,values", MT_QUOTES, ids=[q[0][:40] for q in MT_QUOTES])
def test_multitarget_quote_agrees_with_the_data(template, values):
    check_quote(MT, template, values())


def test_multitarget_claims_without_a_number():
    """The prose's claims that carry no number, checked on the committed study."""
    r = study("multitarget/multitarget.json")
    cells, paired = r["cells"], r["paired"]
    assert not r["clutter_cap_hit"]
    assert len(cells) == 288
    assert sum(c["compile_time_s"] > 1.0 for c in cells) == 16  # "the 16 programs""
    one_lost = [c for c in cells if c["targets"] == 1 and c["lost_track_rate"] > 0]
    assert one_lost and all(c["pd"] < 1 and c["clutter_rate"] > 0 for c in one_lost)
    assert sum(c["association"] == "gnn" for c in one_lost) > len(one_lost) / 2

    def verdicts(g, diff, **kw):
        rows = [
            p
            for p in paired
            if p["group"] == g and p["difference"] == diff and all(p[k] == v for k, v in kw.items())
        ]
        return [p["verdict"] for p in rows]

    one = verdicts("I", "ig - kf", targets=1) + verdicts("III", "ig - kf", targets=1)
    assert one.count("kf better") == len(one) - 1 and one.count("tie") == 1
    several = [v for K in (2, 3, 5) for v in verdicts("I", "ig - kf", targets=K)]
    assert several.count("kf better") > len(several) / 2  # "most cells of group I"
    iii = verdicts("III", "ig - kf")
    assert iii.count("kf better") == len(iii) - 1  # "all but one of group III"
    jg3 = verdicts("III", "jpda - gnn")
    assert 0.4 < jg3.count("jpda better") / len(jg3) < 0.5 and jg3.count("gnn better") == 1
    jg1 = verdicts("I", "jpda - gnn")
    assert jg1.count("tie") > len(jg1) / 2
    for g in ("I", "III"):  # the largest jpda gain: lowest pd, most clutter
        rows = [p for p in paired if p["group"] == g and p["difference"] == "jpda - gnn"]
        best = min(rows, key=lambda p: p["mean_gospa_diff_m"])
        assert (best["pd"], best["clutter_rate"]) == (0.7, 5.0)
    lost = {
        g: np.mean([c["lost_track_rate"] for c in cells if c["group"] == g]) for g in ("I", "III")
    }
    assert lost["I"] > 3 * lost["III"]  # "several times group III's"
    key = ("group", "targets", "pd", "objective", "association")
    at = {
        r_: {tuple(c[k] for k in key): c["mean_gospa_m"] for c in cells if c["clutter_rate"] == r_}
        for r_ in (0.0, 5.0)
    }
    change = {k: at[5.0][k] - at[0.0][k] for k in at[0.0]}
    top = sorted(change, key=change.get)[-5:]
    assert all(k[0] == "III" and k[2] == 0.7 and k[4] == "gnn" for k in top)
    mean_change = {g: np.mean([v for k, v in change.items() if k[0] == g]) for g in ("I", "III")}
    assert abs(mean_change["I"]) < 0.05 and 0.1 < mean_change["III"] < 0.5


# ---------------------------------------------------------------- studies/grid/README.md

GRID = "studies/grid/README.md"
GJ = "grid/sweep.json"
GRID_SIGMAS = (1.25e-5, 2.5e-5, 5e-5, 1e-4, 2e-4, 4e-4, 8e-4, 1.6e-3)


def grid_row(o, g, s):
    rows = study(GJ)["rows"]
    return next(
        r for r in rows if (r["objective"], r["group"]) == (o, g) and math.isclose(r["sigma_r"], s)
    )


def grid_pair(g, s):
    """IG - KF at one point of the grid study: mean, low, high [m]."""
    p = next(p for p in study(GJ)["paired"] if p["group"] == g and math.isclose(p["sigma_r"], s))
    assert (p["objective_a"], p["objective_b"]) == ("ig", "kf")
    return [p["mean_diff_m"], p["ci95_low_m"], p["ci95_high_m"]]


def grid_nees_span(s):
    return span([grid_row(o, g, s)["mean_nees"] for o in ("ig", "kf") for g in ("I", "III")])


GRID_QUOTES = [
    (
        "Regenerate from the repository root ({} s of wall time on the 2-core machine that "
        "`sweep.json` records, {} s of it compiling the two programs",
        lambda: [
            study(GJ)["wall_time_s"],
            sum(c["compile_time_s"] for c in study(GJ)["calls"]),
        ],
    ),
    (
        "the gap grows with the noise: {} m ({}, {}) at 2.5e-5, {} m ({}, {}) at the paper's "
        "1e-4, {} m ({}, {}) at 8e-4",
        lambda: [v for s in (2.5e-5, 1e-4, 8e-4) for v in grid_pair("III", s)],
    ),
    (
        "IG is better at 2.5e-5 and 5e-5 ({} m and {} m)",
        lambda: [grid_pair("I", s)[0] for s in (2.5e-5, 5e-5)],
    ),
    (
        "({} m ({}, {}) at 1e-4), a tie at 4e-4 ({} m ({}, {}))",
        lambda: grid_pair("I", 1e-4) + grid_pair("I", 4e-4),
    ),
    (
        "and IG by {} m ({}, {}) at 8e-4, where KF's filter diverged (mean position NEES {}) "
        "and IG's did not ({})",
        lambda: (
            grid_pair("I", 8e-4)
            + [grid_row("kf", "I", 8e-4)["mean_nees"], grid_row("ig", "I", 8e-4)["mean_nees"]]
        ),
    ),
    (
        "is {} to {} at 1.25e-5, then rises with `sigma_r` to {} to {} at 4e-4",
        lambda: grid_nees_span(1.25e-5) + grid_nees_span(4e-4),
    ),
    (
        "and the errors there ({} to {} m)",
        lambda: span(
            [grid_row(o, g, 1.6e-3)["mean_error_m"] for o in ("ig", "kf") for g in ("I", "III")]
        ),
    ),
    (
        "({} m at 1.25e-5, {} m at 2.5e-5)",
        lambda: [grid_row("ig", "I", s)["mean_error_m"] for s in (1.25e-5, 2.5e-5)],
    ),
]


@pytest.mark.parametrize(
    "template,values", GRID_QUOTES, ids=[" ".join(q[0].split())[:48] for q in GRID_QUOTES]
)
def test_grid_study_quote_agrees_with_the_data(template, values):
    check_quote(GRID, template, values())


def test_grid_study_claims_without_a_number():
    """The grid study README's sets and bounds: the settings of its command, the signs
    of the paired differences, the diverged points, and the agreement with Table 2."""
    doc_ = study(GJ)
    s = doc_["settings"]
    assert (s["trials"], s["steps"], s["seed"], s["metrics_only"]) == (200, 100, 0, True)
    assert s["groups"] == ["I", "III"] and s["horizons"] == [6] and s["swept"] == ["sigma_r"]
    assert sorted({r["sigma_r"] for r in doc_["rows"]}) == pytest.approx(GRID_SIGMAS)
    better = {(p["group"], p["sigma_r"]): p["better"] for p in doc_["paired"]}
    assert all(better[("III", v)] == "kf" for v in GRID_SIGMAS[:-1])
    assert [better[("I", v)] for v in GRID_SIGMAS] == [
        "kf",
        "ig",
        "ig",
        "kf",
        "kf",
        "tie",
        "ig",
        "ig",
    ]
    flagged = {(r["objective"], r["group"], r["sigma_r"]) for r in doc_["rows"] if r["warning"]}
    assert flagged == {(o, g, 1.6e-3) for o in ("ig", "kf") for g in ("I", "III")} | {
        ("kf", "I", 8e-4)
    }
    for g in ("I", "III"):
        for o, bound, final_bound in (("ig", 1e-15, 1e-15), ("kf", 5e-4, 6e-3)):
            r, c = grid_row(o, g, 1e-4), t2(g, o)
            assert abs(r["mean_error_m"] - c["avg_tracking_error_m"]["mean"]) <= bound, (g, o)
            assert abs(r["final_rmse_m"] - c["final_rmse_m"]) <= final_bound, (g, o)
    files = {p.name for p in (ROOT / "studies" / "grid").iterdir()}
    stems = ("sweep", "sweep_paired_sigma_r", "sweep_nees_sigma_r", "sweep_final_sigma_r")
    assert {f"{x}.{e}" for x in stems for e in ("png", "pdf")} <= files


# ---------------------------------------------------------------- docs/design.md

DESIGN = "docs/design.md"


def design_row(g):
    return next(r for r in study("design/study.json")["rows"] if r["group"] == g)


def _ci3(c):
    return [c["mean"], c["ci95_low"], c["ci95_high"]]


def test_design_weights_table():
    w = study("design/study.json")["weights"]
    check_table(
        DESIGN,
        "| weights |",
        [(k,) for k in (*GROUPS, "shared")],
        lambda key: [w[key[0]][f"weights.{n}"] for n in ("w_info", "w_trace", "discount")],
        key_columns=1,
    )


def test_design_result_table():
    cols = ("ig", "kf", "learned", "learned_minus_ig", "learned_minus_kf")
    cols2 = ("shared", "shared_minus_ig", "shared_minus_kf")
    check_table(
        DESIGN,
        "| group | ig | kf | learned |",
        [(g,) for g in GROUPS],
        lambda key: [x for c in (*cols, *cols2) for x in _ci3(design_row(key[0])[c])],
        key_columns=1,
    )
    # the outcome columns name the study's verdicts
    for cells_ in table_rows(DESIGN, "| group | ig | kf | learned |"):
        r = design_row(cells_[0])
        assert cells_[6] == r["learned_vs_best"]["outcome"], cells_[0]
        assert cells_[10] == r["shared_vs_best"]["outcome"], cells_[0]


DESIGN_QUOTES = [
    (
        "The whole study took {} s of wall time",
        lambda: [study("design/study.json")["wall_time_s"]],
    ),
    (
        "In group IV it stopped at a mixture (`w_info = {}`) that was better on the 40-step "
        "training loops but is {} m worse than `kf` over 100 steps",
        lambda: [
            study("design/study.json")["weights"]["IV"]["weights.w_info"],
            design_row("IV")["learned_minus_kf"]["mean"],
        ],
    ),
    (
        "against `kf` in groups I (by {} m) and III (by {} m)",
        lambda: [-design_row(g)["shared_minus_kf"]["mean"] for g in ("I", "III")],
    ),
    (
        "loses** to `ig` in group II by {} m (while beating `kf` there by {} m)",
        lambda: [
            design_row("II")["shared_minus_ig"]["mean"],
            -design_row("II")["shared_minus_kf"]["mean"],
        ],
    ),
]


@pytest.mark.parametrize(
    "template,values", DESIGN_QUOTES, ids=[" ".join(q[0].split())[:48] for q in DESIGN_QUOTES]
)
def test_design_quote_agrees_with_the_data(template, values):
    check_quote(DESIGN, template, values())


def test_design_goal_as_the_study_records_it():
    """ "not reached by either": each learned set loses somewhere."""
    rows = study("design/study.json")["rows"]
    for key in ("learned_vs_best", "shared_vs_best"):
        assert any(r[key]["outcome"] == "loss" for r in rows), key


def chaos_rows(name="design/chaos/design.json"):
    return study(name)["chaos"]


def test_design_chaos_table():
    rows = {str(r["steps"]): r for r in chaos_rows()}
    check_table(
        DESIGN,
        "| steps | altitude: mean gradient |",
        [(k,) for k in rows],
        lambda key: (
            [rows[key[0]]["spread"]["params.altitude"][k] for k in ("mean", "std", "rel_std")]
            + [100 * rows[key[0]]["bank_at_bound"], 100 * rows[key[0]]["accel_at_bound"]]
        ),
        key_columns=1,
    )


def test_design_chaos_claims():
    """The weights' gradient is non-zero in one trial of 16 (std / mean = sqrt(16)) at
    every length; the altitude's mean gradient is within two standard errors of zero."""
    for r in chaos_rows():
        n = study("design/chaos/design.json")["settings"]["trials"]
        assert n == 16
        for leaf, v in r["spread"].items():
            if leaf.startswith("weights."):
                assert v["rel_std"] == pytest.approx(math.sqrt(n), rel=1e-9), (r["steps"], leaf)
        a = r["spread"]["params.altitude"]
        assert abs(a["mean"]) < 2 * a["se"], r["steps"]
    check_quote(
        DESIGN,
        "by {}-{} times its mean over 5-20 steps and by about {} times at 40 steps",
        span([r["spread"]["params.altitude"]["rel_std"] for r in chaos_rows()[:3]])
        + [round(chaos_rows()[-1]["spread"]["params.altitude"]["rel_std"])],
    )


def t100_row(g):
    return next(r for r in study("design/train100/study.json")["rows"] if r["group"] == g)


def test_design_train100_tables():
    w = study("design/train100/study.json")["weights"]
    check_table(
        DESIGN,
        "| weights (100-step training) |",
        [(k,) for k in (*GROUPS, "shared")],
        lambda key: [w[key[0]][f"weights.{n}"] for n in ("w_info", "w_trace", "discount")],
        key_columns=1,
    )
    cols = (
        "learned",
        "learned_minus_ig",
        "learned_minus_kf",
        "shared",
        "shared_minus_ig",
        "shared_minus_kf",
    )
    header = "| group (100-step training) |"
    check_table(
        DESIGN,
        header,
        [(g,) for g in GROUPS],
        lambda key: [x for c in cols for x in _ci3(t100_row(key[0])[c])],
        key_columns=1,
    )
    for cells_ in table_rows(DESIGN, header):
        r = t100_row(cells_[0])
        assert cells_[4] == r["learned_vs_best"]["outcome"], cells_[0]
        assert cells_[8] == r["shared_vs_best"]["outcome"], cells_[0]
    # the same evaluation trials: ig and kf as in the 40-step study
    for g in GROUPS:
        for ref in ("ig", "kf"):
            assert t100_row(g)[ref] == design_row(g)[ref]


T100_QUOTES = [
    (
        "`--steps 100 --out studies/design/train100`, otherwise the same command; {} s of wall time",
        lambda: [study("design/train100/study.json")["wall_time_s"]],
    ),
    (
        "a mixture, `w_info = {}`, `w_trace = {}`, worse than `ig` by {} m), and the shared set "
        "ties in every group but III, where it loses to `kf` by {} m",
        lambda: [
            study("design/train100/study.json")["weights"]["II"]["weights.w_info"],
            study("design/train100/study.json")["weights"]["II"]["weights.w_trace"],
            t100_row("II")["learned_minus_ig"]["mean"],
            t100_row("III")["shared_minus_kf"]["mean"],
        ],
    ),
]


@pytest.mark.parametrize(
    "template,values", T100_QUOTES, ids=[" ".join(q[0].split())[:48] for q in T100_QUOTES]
)
def test_design_train100_quote_agrees_with_the_data(template, values):
    check_quote(DESIGN, template, values())


def test_design_train100_each_set_loses_once():
    """ "Each learned set still loses in one group, a different one each time"."""
    rows = study("design/train100/study.json")["rows"]
    losses = {
        key: [r["group"] for r in rows if r[key]["outcome"] == "loss"]
        for key in ("learned_vs_best", "shared_vs_best")
    }
    assert losses == {"learned_vs_best": ["II"], "shared_vs_best": ["III"]}
    first = study("design/study.json")["rows"]
    assert [r["group"] for r in first if r["learned_vs_best"]["outcome"] == "loss"] == ["IV"]
    assert [r["group"] for r in first if r["shared_vs_best"]["outcome"] == "loss"] == ["II"]


def test_design_truncation_claim():
    """ "changes the mean altitude gradient by less than 0.04% at every length and the
    weights' not at all"."""
    check_quote(
        DESIGN, "changes the mean altitude gradient by less than {}% at every length", [0.04]
    )
    full, cut = chaos_rows(), chaos_rows("design/chaos_truncated/design.json")
    for a, b in zip(full, cut, strict=True):
        assert a["steps"] == b["steps"]
        for leaf, v in a["spread"].items():
            w = b["spread"][leaf]["mean"]
            if leaf.startswith("weights."):
                assert w == v["mean"], (a["steps"], leaf)
            else:
                assert abs(w - v["mean"]) < 4e-4 * abs(v["mean"]), (a["steps"], leaf)
