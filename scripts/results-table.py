#!/usr/bin/env python3
"""Prints a markdown table of eval success (every 10K steps) for run folders.

usage: python3 scripts/results-table.py results/needle-pick/*/s* ...
"""
import csv
import sys
from pathlib import Path


def curve(run):
    with open(Path(run) / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["kind"] == "eval"]
    return {int(r["step"]): float(r["eval/success_rate"]) for r in rows}


def main(runs):
    curves = {run: curve(run) for run in runs}
    steps = sorted({s for c in curves.values() for s in c})
    print("| run | " + " | ".join(f"{s // 1000}K" for s in steps) + " |")
    print("|---|" + "---|" * len(steps))
    for run, c in curves.items():
        name = "/".join(Path(run).parts[-3:])
        print(f"| {name} | " + " | ".join(f"{c[s]:.2f}" if s in c else "" for s in steps) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
