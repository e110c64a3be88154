"""Copy the experiments' tables (``results/<experiment>_<task>.md``) into the README.

``python -m mmil.experiment ... `` rewrites ``results/<experiment>_<task>.md`` after every run;
this puts each of those files, folded (``<details>``), between the README's markers
``<!-- results:begin -->`` and ``<!-- results:end -->``, so that the README shows every table
beside the paper's numbers. ``--check`` only reports whether the README is up to date (exit 1
when it is not).

Usage::

    python scripts/readme_results.py [--readme README.md] [--results results] [--check]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mmil.envs import TASKS

from mmil.atomic import atomic_write_text
from mmil.experiment_plan import EXPERIMENTS

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"


def section(path: Path) -> str:
    """One results file as a folded README section: its title as the summary, its headings
    demoted below the README's."""
    lines = path.read_text().strip().splitlines()
    title = lines[0].lstrip("# ").strip() if lines and lines[0].startswith("# ") else path.stem
    body = [("##" + line) if line.startswith("## ") else line for line in lines[1:]]
    summary = f"{title} (<code>{path.as_posix()}</code>)"
    return "\n".join(["<details>", f"<summary>{summary}</summary>", "", *body, "", "</details>"])


def render(results: Path) -> str:
    """The README region: every results file of the known experiments, in a fixed order."""
    files = [results / f"{e}_{t}.md" for e in EXPERIMENTS for t in TASKS]
    parts = [section(f) for f in files if f.is_file()]
    return "\n\n".join([BEGIN, *parts, END])


def update(readme: str, region: str) -> str:
    """``readme`` with the text between its markers replaced by ``region``."""
    start, end = readme.find(BEGIN), readme.find(END)
    if start < 0 or end < start:
        raise SystemExit(f"the README has no {BEGIN} ... {END} region to fill")
    return readme[:start] + region + readme[end + len(END) :]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--readme", type=Path, default=Path("README.md"))
    parser.add_argument("--results", type=Path, default=Path("results"))
    parser.add_argument("--check", action="store_true", help="exit 1 if the README is stale")
    args = parser.parse_args(argv)
    old = args.readme.read_text()
    new = update(old, render(args.results))
    if args.check:
        print("README tables are up to date" if new == old else "README tables are stale")
        return int(new != old)
    if new != old:
        atomic_write_text(args.readme, new)  # a crash leaves the old README whole
    print(f"{args.readme}: {'updated' if new != old else 'already up to date'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
