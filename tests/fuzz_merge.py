"""Merge the reports of a sharded fuzz run (``LQTJAX_FUZZ_SHARD=i/k``) into one.

    python tests/fuzz_merge.py OUT.json SHARD_0.json SHARD_1.json ...

Concatenates the shards' records, summarises them as one run (the same tables as
``test_zz_fuzz_summary``), prints the counts and exits 1 if any record is wrong or a silent NaN.
"""

import json
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tests.test_fuzz import BAD, JUSTIFIED_REJECTIONS, summarise


def main(argv):
    out, paths = argv[0], argv[1:]
    reports = [json.loads(Path(p).read_text()) for p in paths]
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
