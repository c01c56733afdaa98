"""Read an insnmix marks file (scripts/arm/speed/insnmix.c) into instructions per network call.

A marks file has a `classes ...` header and one line per marker (`mark LABEL vcpu=N class=count ... tK=total`),
then an `exit` line. count.py brackets call i with markers 1000+i and 1000+i+1, so a call's count is the
difference of the two lines (all threads summed; each thread's share kept). Call 0 is the cold call; the warm
count is the mean of calls 1..n, and the largest relative difference between warm calls says how deterministic
the count is.
"""

from __future__ import annotations

from typing import Dict, List

CALL_BASE = 1000


def parse(text: str) -> Dict[str, object]:
    classes: List[str] = []
    marks: Dict[int, Dict[str, object]] = {}
    exit_line = None
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "classes":
            classes = parts[1:]
            continue
        if parts[0] not in ("mark", "exit"):
            raise ValueError(f"marks: unexpected line {line[:80]!r}")
        fields = dict(p.split("=", 1) for p in parts[2:])
        counts = {k: int(fields[k]) for k in classes}
        threads = {int(k[1:]): int(v) for k, v in fields.items() if k.startswith("t") and k[1:].isdigit()}
        entry = {"counts": counts, "threads": threads, "total": sum(counts.values())}
        if parts[0] == "exit":
            exit_line = entry
        else:
            marks[int(parts[1])] = entry
    if not classes:
        raise ValueError("marks: no classes header (not an insnmix marks file?)")
    return {"classes": classes, "marks": marks, "exit": exit_line}


def _delta(a: Dict[str, object], b: Dict[str, object]) -> Dict[str, object]:
    counts = {k: b["counts"][k] - a["counts"][k] for k in b["counts"]}
    threads = {t: b["threads"].get(t, 0) - a["threads"].get(t, 0) for t in b["threads"]}
    return {"counts": counts, "total": sum(counts.values()), "threads": {t: n for t, n in threads.items() if n}}


def calls(text: str) -> Dict[str, object]:
    """Per-call counts, the warm mean and its spread, start-up before the first call."""
    parsed = parse(text)
    marks = parsed["marks"]
    labels = sorted(k for k in marks if k >= CALL_BASE)
    if len(labels) < 2:
        raise ValueError(f"marks: {len(labels)} call markers; the counted script did not finish a call")
    per_call = [_delta(marks[a], marks[b]) for a, b in zip(labels, labels[1:])]
    warm = per_call[1:] or per_call
    mean = {k: sum(c["counts"][k] for c in warm) / len(warm) for k in parsed["classes"]}
    totals = [c["total"] for c in warm]
    spread = (max(totals) - min(totals)) / (sum(totals) / len(totals)) if len(totals) > 1 else None
    startup = marks[labels[0]]["total"] if labels else None
    return {
        "classes": parsed["classes"],
        "calls": per_call,
        "warm": {"counts": mean, "total": sum(mean.values()), "n": len(warm), "spread": spread},
        "cold_total": per_call[0]["total"],
        "startup_total": startup,
    }
