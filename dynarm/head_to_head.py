"""A policy against a no-training baseline scene by scene, on one set of the evaluation suite.

Trial *i* of a set is the same scenario for a policy and for a baseline, so their ``per_trial``
outcomes (:func:`dynarm.evaluate.per_trial`) say in how many scenes both succeed, only the
policy, only the baseline or neither, and on the scenes both succeed, by how many steps and
metres the policy's path differs (median). A run's ``suite/summary.md`` has the table of
:func:`head_to_head_markdown`; the suite's summary across runs (``dynarm.tools.suite_table``)
the mean over seeds of :func:`head_to_head`'s counts.
"""

from __future__ import annotations

import statistics

BASELINE_NAMES = {"random": "Random", "ik": "IK alone", "potential_field": "Potential field"}
# The baselines a policy is compared with scene by scene (random never succeeds), named as in a sentence.
H2H_BASELINES = {"potential_field": "potential field", "ik": "IK alone"}
H2H_KEYS = ("both", "only_policy", "only_baseline", "neither", "only_policy_t", "only_baseline_t", "d_steps", "d_path",
            "path_ratio")


def comparable(r: dict, baseline_set: dict, base: str) -> str | None:
    """Why run result ``r`` of one set cannot be compared scene by scene with controller ``base``
    of that set's baseline results (``{"set": ..., "controllers": ...}``, {} if none); None if it can."""
    b = baseline_set.get("controllers", {}).get(base)
    if b is None:
        return "no baseline results for the set"
    if "per_trial" not in r:
        return "no per-trial results in the run's file (evaluated before they were recorded)"
    if "per_trial" not in b:
        return "no per-trial results in the baselines' file"
    if r["set"]["hash"] != baseline_set["set"]["hash"]:
        return f"other scenes (set hash {r['set']['hash']}, the baselines' {baseline_set['set']['hash']})"
    if len(r["per_trial"]["outcome"]) != len(b["per_trial"]["outcome"]):
        return f"{len(r['per_trial']['outcome'])} trials against the baselines' {len(b['per_trial']['outcome'])}"
    return None


def head_to_head(r: dict, baseline_set: dict, base: str) -> dict:
    """Run result ``r`` against controller ``base`` of ``baseline_set``, scene by scene (check
    :func:`comparable` first): the scenes both succeed in (``both``), only the policy
    (``only_policy``), only the baseline (``only_baseline``), neither (``neither``); of the
    one-sided ones, those the other timed out in rather than collided (``only_policy_t``: the
    baseline stalled, as a potential field in a local minimum; ``only_baseline_t``); and over
    the scenes both succeed in, the median of policy − baseline in steps (``d_steps``) and in
    path length (``d_path``, m), and the median of policy ÷ baseline path length (``path_ratio``:
    1.2 is a path 20 % longer; scenes where the baseline did not move left out), None without such a scene."""
    return compare_trials(r["per_trial"], baseline_set["controllers"][base]["per_trial"])


def compare_trials(policy: dict, baseline: dict) -> dict:
    """:func:`head_to_head` of two ``per_trial`` objects of the same scenes."""
    a, b = policy["outcome"], baseline["outcome"]
    both, only_p, only_b = split_scenes(a, b)

    def median_diff(key):
        return statistics.median(policy[key][i] - baseline[key][i] for i in both) if both else None

    return {"both": len(both), "only_policy": len(only_p), "only_baseline": len(only_b),
            "neither": len(a) - len(both) - len(only_p) - len(only_b),
            "only_policy_t": sum(b[i] == "t" for i in only_p), "only_baseline_t": sum(a[i] == "t" for i in only_b),
            "d_steps": median_diff("steps"), "d_path": median_diff("path_length"),
            "path_ratio": _median_ratio(policy["path_length"], baseline["path_length"], both)}


def _median_ratio(p: list[float], b: list[float], scenes: list[int]) -> float | None:
    """Median of p[i] / b[i] over ``scenes`` where b[i] > 0 (a path of no length has no ratio); None if none."""
    ratios = [p[i] / b[i] for i in scenes if b[i] > 0]
    return statistics.median(ratios) if ratios else None


def split_scenes(policy_outcome: str, baseline_outcome: str) -> tuple[list[int], list[int], list[int]]:
    """The scene indices both succeed in, only the policy, only the baseline, from two
    ``per_trial`` outcome strings of the same scenes."""
    a, b = policy_outcome, baseline_outcome
    if len(a) != len(b):
        raise ValueError(f"{len(a)} trials against {len(b)}: not the same scenes")
    return ([i for i, (x, y) in enumerate(zip(a, b)) if x == y == "s"],
            [i for i, (x, y) in enumerate(zip(a, b)) if x == "s" != y],
            [i for i, (x, y) in enumerate(zip(a, b)) if y == "s" != x])


def _diff_words(d: float | None, unit: str, less: str, more: str, digits: int) -> str:
    """``policy faster by 3 steps`` for d = -3 (policy − baseline); ``same`` when it rounds to 0."""
    if d is None:
        return "–"
    v = round(abs(d), digits)
    return "same" if v == 0 else f"policy {less if d < 0 else more} by {v:g} {unit}"


def _one_sided(n: int, timed_out: int) -> str:
    return f"{n} ({timed_out} timeout{'s' if timed_out != 1 else ''})" if timed_out else str(n)


def head_to_head_markdown(results: dict, baselines: dict) -> str:
    """One run's results ({set: results}) against the baselines of :data:`H2H_BASELINES`, scene
    by scene: one table, a row per set and baseline, then a note per comparison left out."""
    lines = ["Scene by scene (trial i is the same scene for the policy and the baseline): how many scenes both "
             "succeed in, only the policy, only the baseline, neither; in brackets, of the one-sided ones, those "
             "where the loser timed out (stalled short of the target, as a potential field in a local minimum) "
             "rather than collided. Steps and path: median of policy − baseline over the scenes both succeed in.", "",
             "| Set | Against | Both | Only policy | Only baseline | Neither | Steps (both succeed) "
             "| Path (both succeed) |", "|---|---|---|---|---|---|---|---|"]
    rows, notes = 0, []
    for name, r in results.items():
        why = {base: comparable(r, baselines.get(name, {}), base) for base in H2H_BASELINES}
        if len(set(why.values())) == 1 and why[next(iter(why))] is not None:  # one reason for both: one note
            notes.append(f"- {name}: left out, {why[next(iter(why))]}.")
            continue
        for base, label in H2H_BASELINES.items():
            if why[base] is not None:
                notes.append(f"- {name} against {label}: left out, {why[base]}.")
                continue
            rows += 1
            h = head_to_head(r, baselines[name], base)
            lines.append(f"| {name} | {BASELINE_NAMES[base]} | {h['both']} | {_one_sided(h['only_policy'], h['only_policy_t'])} | "
                         f"{_one_sided(h['only_baseline'], h['only_baseline_t'])} | {h['neither']} | "
                         f"{_diff_words(h['d_steps'], 'steps', 'faster', 'slower', 1)} | "
                         f"{_diff_words(h['d_path'], 'm', 'shorter', 'longer', 3)} |")
    if not rows:
        lines = lines[:1]
    return "\n".join(lines + ([""] + notes if notes else [])) + "\n"
