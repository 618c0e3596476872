"""Run the test suite (the README's `make test`) and fail unless at least one test passed.

pytest exits 0 when every collected test is skipped; a suite that runs nothing must count
as a failure, so this wrapper counts passed tests through a tiny plugin.
"""
from __future__ import annotations

import os
import sys

import pytest


class _Counter:
    def __init__(self) -> None:
        self.passed = 0

    def pytest_runtest_logreport(self, report):  # noqa: D401 (pytest hook)
        if report.when == "call" and report.passed:
            self.passed += 1


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    counter = _Counter()
    code = pytest.main(["-q", "-p", "no:cacheprovider", os.path.join(root, "test"), *argv],
                       plugins=[counter])
    if code == 0 and counter.passed == 0:
        print("run_tests: no test passed: this counts as a failure", file=sys.stderr)
        return 1
    print(f"run_tests: {counter.passed} tests passed" + (f"; pytest exit code {code}: FAILED" if code else ""))
    return int(code)


if __name__ == "__main__":
    sys.exit(main())
