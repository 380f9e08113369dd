"""``make fuzz``: every target (or the ones named) for ``--seconds`` each, one after the
other, from the saved corpus and the generated reproducers. New inputs and crashes go to
``--work``/<target>/; a summary line per target says how many inputs ran. Exit status 1
when any target crashed (its reproducer is named)."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

from tests.fuzz.seeds import generated
from tests.fuzz.targets import CORPUS, TARGETS

REPO = Path(__file__).resolve().parents[2]
_DONE = re.compile(r"Done (\d+) runs in (\d+) second")


def fuzz(name: str, seconds: int, work: Path, extra: list[str]) -> tuple[int, list[Path]]:
    """Inputs run and crash files of one target."""
    folder = work / name
    found, seeds = folder / "found", folder / "generated"
    found.mkdir(parents=True, exist_ok=True)
    seeds.mkdir(exist_ok=True)
    for file, data in generated(name).items():
        (seeds / file).write_bytes(data)
    before = set(folder.glob("crash-*")) | set(folder.glob("timeout-*"))
    run = subprocess.run(
        [
            sys.executable, "-m", "tests.fuzz.run", name, str(found), str(CORPUS / name),
            str(seeds), f"-max_total_time={seconds}", "-timeout=30", "-rss_limit_mb=2048",
            "-max_len=65536", f"-artifact_prefix={folder}/", *extra,
        ],
        cwd=REPO, capture_output=True, text=True,
    )  # fmt: skip
    (folder / "log.txt").write_text(run.stdout + run.stderr)
    crashes = sorted((set(folder.glob("crash-*")) | set(folder.glob("timeout-*"))) - before)
    done = _DONE.search(run.stderr)
    runs = (
        int(done.group(1))
        if done
        else max(map(int, re.findall(r"^#(\d+)", run.stderr, re.M)), default=0)
    )
    return runs, crashes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("targets", nargs="*", help=f"default: all of {', '.join(TARGETS)}")
    parser.add_argument("--seconds", type=int, default=300)
    parser.add_argument("--work", type=Path, default=REPO / ".fuzz")
    parser.add_argument("--libfuzzer", action="append", default=[], help="e.g. -seed=1")
    args = parser.parse_args(argv)
    unknown = [t for t in args.targets if t not in TARGETS]
    if unknown:
        parser.error(f"unknown targets {unknown}; known: {', '.join(TARGETS)}")
    failed = False
    for name in args.targets or TARGETS:
        runs, crashes = fuzz(name, args.seconds, args.work, args.libfuzzer)
        verdict = "ok" if not crashes else "CRASH " + " ".join(str(c) for c in crashes)
        print(f"{name:22} {runs:>10} inputs in {args.seconds} s  {verdict}", flush=True)
        failed |= bool(crashes)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
