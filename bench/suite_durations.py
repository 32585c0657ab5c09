"""Where the test suite's time goes, per test file: the seconds of each file's tests (setup, call and
teardown) from pytest's JUnit XML, and with a second report, the two side by side.

    .venv/bin/python -m pytest --junitxml=before.xml          # on one tree, then on another
    python bench/suite_durations.py before.xml [after.xml] [--top 25]

One JSON object per file, slowest first (of the first report), then one with the totals. Under
`pytest -n N` the files' seconds add up to more than the wall time: they ran side by side.
"""
from __future__ import annotations

import argparse
import json
import xml.etree.ElementTree as ET
from collections import defaultdict


def seconds_per_file(path: str) -> dict[str, float]:
    """JUnit XML -> {test file: seconds of its test cases}."""
    per_file: dict[str, float] = defaultdict(float)
    for case in ET.parse(path).getroot().iter("testcase"):
        module = case.get("classname", "").split(".")
        # classname is "tests.test_x" or "tests.test_x.TestClass"
        name = next((f"{'/'.join(module[:i + 1])}.py" for i in range(len(module)) if module[i].startswith("test_")),
                    case.get("file", "?"))
        per_file[name] += float(case.get("time", 0.0))
    return dict(per_file)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reports", nargs="+", help="one or two JUnit XML files (--junitxml)")
    parser.add_argument("--top", type=int, default=None, help="only the N slowest files")
    args = parser.parse_args()
    if len(args.reports) > 2:
        parser.error("one report, or two to compare")
    runs = [seconds_per_file(p) for p in args.reports]
    files = sorted(runs[0], key=runs[0].get, reverse=True)
    files += sorted(set().union(*runs[1:]) - set(files))
    for name in files[: args.top]:
        row = {"file": name, "before_s" if len(runs) == 2 else "s": round(runs[0].get(name, 0.0), 1)}
        if len(runs) == 2:
            after = runs[1].get(name, 0.0)
            row |= {"after_s": round(after, 1), "ratio": round(row["before_s"] / after, 2) if after else None}
        print(json.dumps(row))
    totals = [round(sum(r.values()), 1) for r in runs]
    print(json.dumps({"total_test_s": totals if len(totals) == 2 else totals[0], "files": len(files)}))


if __name__ == "__main__":
    main()
