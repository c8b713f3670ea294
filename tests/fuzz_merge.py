"""Merge the reports of a sharded fuzz run (``LQTJAX_FUZZ_SHARD=i/k``) into one.

    python tests/fuzz_merge.py OUT.json SHARD_0.json SHARD_1.json ...

Concatenates the shards' records, summarises them as one run (the same tables as
``test_zz_fuzz_summary``), prints the counts and exits 1 if any record is wrong or a silent NaN.
Reports of the limit families (``"suite": "limits"``, tests/constrained/test_fuzz_limits.py)
are merged with that file's summary (exit 1 on any max_iter, dishonest or wrong path).
"""

import json
import sys
from collections import Counter
from pathlib import Path

_TESTS = Path(__file__).resolve().parent
sys.path[:0] = [str(_TESTS.parent), str(_TESTS), str(_TESTS / "core"), str(_TESTS / "constrained")]

from test_fuzz import BAD, JUSTIFIED_REJECTIONS, summarise  # noqa: E402


def merge_limits(out, reports):
    import test_fuzz_limits as L

    records = [r for rep in reports for r in rep["records"]]
    merged = {"suite": "limits", "profile": reports[0]["profile"],
              "shards": sorted(rep["shard"] for rep in reports),
              "draws": len({(r["family"], r["seed"]) for r in records}), "paths": len(records),
              "counts": dict(Counter(r["class"] for r in records)),
              "summary": L.summarise(records), "bad": [r for r in records if r["class"] in L.BAD]}
    Path(out).write_text(json.dumps(merged, indent=1, default=str))
    print(f"{merged['draws']} draws, {len(records)} paths from {len(reports)} shards: "
          f"{merged['counts']}")
    return 1 if merged["bad"] else 0


def main(argv):
    out, paths = argv[0], argv[1:]
    reports = [json.loads(Path(p).read_text()) for p in paths]
    if reports and reports[0].get("suite") == "limits":
        return merge_limits(out, reports)
    records = [r for rep in reports for r in rep["records"]]
    shards = sorted(rep["shard"] for rep in reports)
    first = reports[0]
    merged = {"profile": first["profile"], "shards": shards, "terminal": first["terminal"],
              "batch": first["batch"], "tol": first["tol"], "examples": len(records),
              "summary": summarise(records),
              "justified_rejections": [j[3] for j in JUSTIFIED_REJECTIONS]}
    Path(out).write_text(json.dumps(merged, indent=1, default=str))
    for key, s in merged["summary"].items():
        print(key, s["counts"])
    bad = Counter(r["class"] for r in records if r["class"] in BAD)
    print(f"{len(records)} problems from {len(shards)} shards; bad: {dict(bad)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
