"""Run one fuzz target under atheris (coverage-guided, libFuzzer's options):

    python -m tests.fuzz.run NAME [CORPUS_DIR ...] [-max_total_time=S] [libFuzzer options]

The code under test is instrumented for coverage as it is imported. New inputs go to the
first directory given; a crash is written as ``crash-…`` (``-artifact_prefix``)."""

from __future__ import annotations

import sys

import atheris


def main() -> None:
    name, argv = sys.argv[1], [sys.argv[0], *sys.argv[2:]]
    from tests.fuzz.targets import load

    with atheris.instrument_imports(include=["drivers", "vsd", "tests.fuzz"]):
        target = load(name)
    atheris.Setup(argv, target)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
