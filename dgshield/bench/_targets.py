"""Benchmark targets a machine can check.

A suite states a row's target twice, once for people and once for the check:
``target("p50 <= 15 us, p99 <= 30 us", ("p50", "<=", 15), ("p99", "<=", 30))`` gives the row
fields ``target`` (the text) and ``checks`` (``[field, op, bound]`` lists, ``op`` one of ``<``,
``<=``, ``>``, ``>=``, ``==``). ``judge(row)`` adds ``passed``: True when every check holds,
False when one fails (its field missing, not a number or NaN counts as failing: a measurement
that did not happen has not met its target) with the failing checks under ``failed_checks``,
and None for a row without checks (reported only, ``target`` "(reported)" unless the row says
more). ``dgshield bench --check`` exits non-zero when a row has ``passed`` False.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterable

__all__ = ["OPERATORS", "REPORTED", "target", "judge", "judge_rows", "summary"]

OPERATORS = {"<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge,
             "==": operator.eq}
REPORTED = "(reported)"


def _check(check) -> list:
    try:
        field, op, bound = check
    except (TypeError, ValueError):
        raise ValueError(f"check: expected (field, op, bound), got {check!r}") from None
    if not isinstance(field, str) or not field:
        raise TypeError(f"check field: expected a non-empty str, got {field!r}")
    if op not in OPERATORS:
        raise ValueError(f"check op: expected one of {sorted(OPERATORS)}, got {op!r}")
    if isinstance(bound, bool) or not isinstance(bound, (int, float)) or math.isnan(bound):
        raise TypeError(f"check bound: expected a number, got {bound!r}")
    return [field, op, bound]


def target(text: str, *checks) -> dict:
    """The row fields of a target: its text and its ``(field, op, bound)`` checks."""
    if not checks:
        raise ValueError("target: expected at least one (field, op, bound) check; a row without "
                         "one is reported only and needs no target()")
    return {"target": str(text), "checks": [_check(c) for c in checks]}


def _failure(row: dict, field: str, op: str, bound) -> str | None:
    """None when ``row[field] op bound`` holds, else what failed."""
    value = row.get(field)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{field} = {value!r} (no number) {op} {bound}"
    if math.isnan(value) or not OPERATORS[op](value, bound):
        return f"{field} = {value:.6g}, expected {op} {bound}"
    return None


def judge(row: dict) -> dict:
    """``row`` with ``target``, ``checks``, ``passed`` (and ``failed_checks`` where it failed)."""
    checks = [_check(c) for c in row.get("checks") or []]
    out = {**row, "target": row.get("target") or REPORTED, "checks": checks}
    out.pop("failed_checks", None)
    if not checks:
        out["passed"] = None
        return out
    failed = [f for f in (_failure(row, *c) for c in checks) if f is not None]
    out["passed"] = not failed
    if failed:
        out["failed_checks"] = failed
    return out


def judge_rows(rows: Iterable[dict]) -> list[dict]:
    return [judge(r) for r in rows]


def summary(rows: Iterable[dict]) -> tuple[str, bool]:
    """A line per judged row (PASS / FAIL / ---- for reported rows) and a count, and whether no
    row failed."""
    rows = list(rows)
    lines, counts = [], {True: 0, False: 0, None: 0}
    for r in rows:
        passed = r.get("passed")
        counts[passed] += 1
        mark = {True: "PASS", False: "FAIL", None: "----"}[passed]
        detail = "; ".join(r.get("failed_checks") or []) if passed is False else ""
        lines.append(f"{mark}  {r.get('name', '?'):<34} {r.get('target', REPORTED)}"
                     + (f"  [{detail}]" if detail else ""))
    lines.append(f"{counts[True]} passed, {counts[False]} failed, {counts[None]} reported only "
                 f"(no target)")
    return "\n".join(lines), counts[False] == 0
