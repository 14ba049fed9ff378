"""`python -m priorzoo.report RESULTS [--out DIR] [--prior-lines CSV] [--frame N] [--seed S]`:
the report for a results CSV (or a bench output directory holding results.csv). `--demo` writes
the report of a synthetic table instead. Mistakes print one line and exit with code 2."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from priorzoo.errors import UsageError


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(prog="python -m priorzoo.report", description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="?", help="results.csv, or a directory holding it")
    ap.add_argument("--out", type=Path, help="report directory (default: RESULTS_DIR/report)")
    ap.add_argument("--prior-lines", type=Path, help="CSV with task, name, success_rate (priors alone)")
    ap.add_argument("--frame", type=int, help="compare final success at this frame budget")
    ap.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    ap.add_argument("--scale", help="recorded in the report's provenance")
    ap.add_argument("--demo", action="store_true", help="report on a synthetic table")
    args = ap.parse_args(argv)
    from priorzoo.report import collect_meta, load_prior_lines, load_results, write_report
    from priorzoo.report.synthetic import synthetic_prior_lines, synthetic_results

    try:
        if args.demo:
            results, lines = synthetic_results(), synthetic_prior_lines()
            out = args.out or Path("report-demo")
        else:
            if not args.results:
                raise UsageError("give a results CSV (or a directory holding results.csv), or --demo")
            results = load_results(args.results)
            lines = load_prior_lines(args.prior_lines) if args.prior_lines else None
            src = Path(args.results)
            out = args.out or (src if src.is_dir() else src.parent) / "report"
        meta = collect_meta(shlex.join(["python", "-m", "priorzoo.report", *argv]))
        if args.scale:
            meta["scale"] = args.scale
        readme = write_report(results, out, lines, meta, frame=args.frame, seed=args.seed)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(readme)
    return 0


if __name__ == "__main__":
    sys.exit(main())
