"""Run one benchmark and write its page: ``bench/results/<name>.md`` with what it measures (the
benchmark's docstring), the command, the machine and the figures it printed, and
``bench/results/<name>.json`` (the benchmark's own ``--json``).

    python bench/page.py views            # runs bench/views.py --json bench/results/views.json
    python bench/page.py service -- --requests 20

``make bench`` writes every page this way.
"""

from __future__ import annotations

import argparse
import ast
import datetime
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).parent
RESULTS = HERE / "results"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name", help="the benchmark: bench/<name>.py")
    parser.add_argument("extra", nargs="*", help="its own options, after --")
    args = parser.parse_args()
    script = HERE / f"{args.name}.py"
    if not script.exists():
        parser.error(f"no benchmark {script}")
    doc = ast.get_docstring(ast.parse(script.read_text())) or ""
    command = ["python", f"bench/{args.name}.py", *args.extra, "--json",
               f"bench/results/{args.name}.json"]
    run = subprocess.run([sys.executable, *command[1:]], cwd=HERE.parent, text=True,
                         capture_output=True)
    lines = [line for line in run.stdout.splitlines() if not line.startswith("pybullet build")]
    if run.returncode:
        sys.stderr.write(run.stderr)
        return run.returncode
    first, _, rest = doc.partition("\n\n")
    first = " ".join(first.split()).removeprefix("Benchmark: ")
    title, _, more = first.partition(". ")
    title = title.rstrip(".")
    page = [
        f"# {title[:1].upper()}{title[1:]}",
        "",
        *([more, ""] if more else []),
        rest.strip(),
        "",
        "## The figures",
        "",
        f"`{' '.join(command)}` on {datetime.date.today().isoformat()}, "
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()} "
        "(a shared, noisy machine: read the ratios within one run, not the milliseconds "
        "across runs):",
        "",
        "```",
        *lines,
        "```",
        "",
    ]
    path = RESULTS / f"{args.name}.md"
    notes = written_after_the_figures(path.read_text()) if path.exists() else ""
    path.write_text("\n".join(page) + (f"\n{notes}" if notes else ""))
    print("\n".join(lines))
    return 0


def written_after_the_figures(page: str) -> str:
    """The sections of an existing page after its figures (what was written about earlier
    runs and changes): a new run replaces the figures, and keeps those."""
    _, found, after = page.partition("\n## The figures\n")
    start = re.search(r"^## ", after, re.MULTILINE) if found else None
    return after[start.start():] if start else ""


if __name__ == "__main__":
    sys.exit(main())
