"""The command-line parser of the mocap-* tools: one-line errors, negative numbers in any
float notation."""
from __future__ import annotations

import argparse
import re
import sys
from decimal import Decimal, InvalidOperation
from typing import NoReturn, Optional, Sequence

#: a negative number that argparse would take for an option: exponent notation ("-1e-05",
#: "-3.2E+2"), "inf" / "nan" spellings are left as they are (no user means them as values)
_NEGATIVE_EXPONENT = re.compile(r"^-(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")


def plain_negative_numbers(argv: Sequence[str]) -> list[str]:
    """``argv`` with negative numbers in exponent notation written out as plain decimals of
    the same value (``-1e-05`` -> ``-0.00001``, exact): argparse reads the exponent form as an
    option ("expected 16 arguments" for a pasted matrix)."""
    out = []
    for tok in argv:
        if _NEGATIVE_EXPONENT.match(tok):
            try:
                tok = format(Decimal(tok), "f")
            except InvalidOperation:  # not reachable for the pattern; keep the token
                pass
        out.append(tok)
    return out


class ToolParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are one line (``prog: error: ...; --help for
    the usage``, exit 2) instead of the usage block, and which accepts negative numbers in
    exponent notation as values."""

    def parse_args(self, args: Optional[Sequence[str]] = None, namespace=None):  # type: ignore[override]
        args = sys.argv[1:] if args is None else args
        return super().parse_args(plain_negative_numbers(list(args)), namespace)

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (--help for the usage)\n")
