"""Two revisions of the code, one benchmark, side by side in one run.

This machine's speed drifts by up to 2x over minutes, so a figure measured today is not comparable
with one measured yesterday. This script checks out each revision given into a temporary git
worktree and runs the same benchmark from each in turn, round after round (A, B, A, B, ...), with
the current environment's Python (``PYTHONPATH`` points at the worktree, so the revision's own
packages are imported; its C extensions, those its ``pyproject.toml`` declares, are compiled into
it first; the compiled kernels' caches are the worktree's own, and the first round
of each revision is a warm-up that is not counted unless ``--rounds`` is 1). It prints, per
figure the benchmark reports, the median of each revision's rounds, their ratio, and every round's
value, as one JSON document.

A figure is a number in the benchmark's JSON output (one document, or one document per line as
``bench/physics.py`` prints) whose path matches ``--figures`` (a regular expression; by default
rates, times per step and real-time factors). Lists of records with an ``n`` field are keyed by
it (``results[n=100].us_per_step``). Higher is better for rates and factors, lower for times: the
``faster`` column says which revision won each figure, by how much, judged by the figure's name.

Usage::

    python bench/compare.py BENCH [--rev A] [--rev B] [--rounds 3] [--out FILE] [-- BENCH_ARGS ...]

e.g. ``python bench/compare.py coordinator.py --rev 659b917 --rev HEAD``. ``BENCH`` is a file
name in ``bench/``. Without ``--rev`` it compares ``HEAD~1`` with the working tree as it is
(uncommitted changes included). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_FIGURES = r"(per_s|us_per|_us$|rtf|real_time_factor|wall_s$|cpu_s$)"
WORKTREE = "worktree"
"""The ``--rev`` value that means the working tree as it is, uncommitted changes included."""


def flatten(doc, prefix: str = "") -> dict[str, float]:
    """Every number in a JSON value, keyed by its path; list items with an ``n`` are keyed by it."""
    out: dict[str, float] = {}
    if isinstance(doc, bool):
        return out
    if isinstance(doc, (int, float)):
        out[prefix] = float(doc)
    elif isinstance(doc, dict):
        for k, v in doc.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            tag = f"n={v['n']}" if isinstance(v, dict) and "n" in v else str(i)
            out.update(flatten(v, f"{prefix}[{tag}]"))
    return out


def parse_output(text: str) -> dict[str, float]:
    """A benchmark's stdout: one JSON document, or one per line (each keyed by its ``n`` if it has one)."""
    text = text.strip()
    try:
        return flatten(json.loads(text))
    except json.JSONDecodeError:
        pass
    out: dict[str, float] = {}
    for i, line in enumerate(l for l in text.splitlines() if l.strip().startswith("{")):
        doc = json.loads(line)
        out.update(flatten(doc, f"n={doc['n']}" if "n" in doc else f"line{i}"))
    return out


def lower_is_better(path: str) -> bool:
    """Times per unit of work and CPU loads are better low; rates and real-time factors better high.
    The leaf decides if it names either (``us_per_step``, ``steps_per_s``); else the path's nearest
    segment that does (``us_per_vehicle_tick.mean``, ``cpu_load.gcs``)."""
    for segment in reversed(re.split(r"[.\[\]]", path)):
        if re.search(r"(per_s$|rtf|real_time_factor|factor)", segment):
            return False
        if re.search(r"(us_per|_us$|_ms$|^ms_|wall_s$|cpu_s|_s_per_|^cpu_load$)", segment):
            return True
    return False


def compare(figures_by_rev: dict[str, list[dict[str, float]]], pattern: str) -> list[dict]:
    """Per figure present in every revision's every counted round: medians, ratio, the winner."""
    revs = list(figures_by_rev)
    keys = set.intersection(*(set(r) for rounds in figures_by_rev.values() for r in rounds))
    rx = re.compile(pattern)
    rows = []
    for key in sorted(k for k in keys if rx.search(k)):
        med = {rev: statistics.median(r[key] for r in figures_by_rev[rev]) for rev in revs}
        a, b = med[revs[0]], med[revs[-1]]
        row = {"figure": key, "median": med, "rounds": {rev: [r[key] for r in figures_by_rev[rev]] for rev in revs}}
        if a > 0 and b > 0 and len(revs) == 2:
            row[f"{revs[1]} / {revs[0]}"] = round(b / a, 3)
            better_b = b < a if lower_is_better(key) else b > a
            gain = max(a, b) / min(a, b) - 1.0
            row["faster"] = f"{revs[1] if better_b else revs[0]} by {100 * gain:.0f} %"
        rows.append(row)
    return rows


def _checkout(rev: str, into: Path) -> Path:
    if rev == WORKTREE:
        return ROOT
    sha = subprocess.run(
        ["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], cwd=ROOT, capture_output=True, text=True
    )
    if sha.returncode != 0:
        raise SystemExit(f"compare.py: --rev {rev}: not a commit of this repository ({sha.stderr.strip()})")
    path = into / sha.stdout.strip()[:12]
    subprocess.run(["git", "worktree", "add", "--detach", "-q", str(path), sha.stdout.strip()], cwd=ROOT, check=True)
    _build_extensions(path)
    return path


def _build_extensions(tree: Path) -> None:
    """Compile the C extensions that ``tree``'s pyproject.toml declares, in place (what the editable
    install does for the working tree), so that the revision runs with them."""
    config = tomllib.loads((tree / "pyproject.toml").read_text())
    include = sysconfig.get_paths()["include"]
    suffix = sysconfig.get_config_var("EXT_SUFFIX")
    for ext in config.get("tool", {}).get("setuptools", {}).get("ext-modules", []):
        target = tree / (ext["name"].replace(".", "/") + suffix)
        sources = [str(tree / src) for src in ext["sources"]]
        flags = ext.get("extra-compile-args", [])
        subprocess.run(["cc", "-shared", "-fPIC", *flags, f"-I{include}", *sources, "-o", str(target)], check=True)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    bench_args: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, bench_args = argv[:i], argv[i + 1 :]
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bench", help="a benchmark file name in bench/, e.g. coordinator.py")
    ap.add_argument(
        "--rev",
        action="append",
        default=None,
        help=f"a git revision (twice: A then B); '{WORKTREE}' is the working tree as it is "
        f"(default: HEAD~1 and {WORKTREE})",
    )
    ap.add_argument("--rounds", type=int, default=3, help="counted rounds per revision, after one warm-up (default 3)")
    ap.add_argument("--figures", default=DEFAULT_FIGURES, help="regular expression the figures' paths match")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per benchmark run, wall s")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    revs = args.rev or ["HEAD~1", WORKTREE]
    if len(revs) != 2 or revs[0] == revs[1]:
        ap.error("give --rev twice, two different revisions")
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    if not (ROOT / "bench" / args.bench).is_file():
        ap.error(f"bench/{args.bench}: no such benchmark")
    with tempfile.TemporaryDirectory(prefix="bench-compare-") as tmp:
        trees = {rev: _checkout(rev, Path(tmp)) for rev in revs}
        try:
            figures: dict[str, list[dict[str, float]]] = {rev: [] for rev in revs}
            total = (args.rounds + (1 if args.rounds > 1 else 0)) * len(revs)
            done = 0
            for round_i in range(args.rounds + (1 if args.rounds > 1 else 0)):
                for rev in revs:
                    tree = trees[rev]
                    script = tree / "bench" / args.bench
                    if not script.is_file():
                        raise SystemExit(f"compare.py: bench/{args.bench} does not exist at {rev}")
                    env = {**os.environ, "PYTHONPATH": str(tree)}
                    t0 = time.monotonic()
                    proc = subprocess.run(
                        [sys.executable, str(script), *bench_args],
                        cwd=tree,
                        env=env,
                        capture_output=True,
                        text=True,
                        timeout=args.timeout,
                    )
                    done += 1
                    warm = args.rounds > 1 and round_i == 0
                    print(
                        f"[{done}/{total}] {rev}: bench/{args.bench} {'(warm-up) ' if warm else ''}"
                        f"{time.monotonic() - t0:.0f} s, exit {proc.returncode}",
                        file=sys.stderr,
                        flush=True,
                    )
                    if proc.returncode != 0:
                        raise SystemExit(f"compare.py: bench/{args.bench} at {rev} failed:\n{proc.stderr[-2000:]}")
                    if not warm:
                        figures[rev].append(parse_output(proc.stdout))
        finally:
            for rev, tree in trees.items():
                if tree != ROOT:
                    subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, check=False)
    result = {
        "bench": args.bench,
        "bench_args": bench_args,
        "revisions": revs,
        "rounds": args.rounds,
        "loadavg_end": list(os.getloadavg()),
        "cpus": os.cpu_count(),
        "figures": compare(figures, args.figures),
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n", "utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
