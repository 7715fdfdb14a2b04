#!/usr/bin/env python3
"""Prints markdown tables of eval success (every 10K steps) for run folders.

usage: python3 scripts/results-table.py [--summary | --unseen | --reference | --commands | --readme FILE] RUN...
(e.g. results/needle-pick/*/s*)

--summary: one row per run group (the folder above s<seed>) with each seed's final eval
success, their mean and (population) standard deviation, the same for the final policy over
50 unseen episodes (unseen-eval.json), and the replay.demos setting read from each run's
config.toml; a group whose runs disagree on the setting is refused.
--unseen: the curves of every evaluated policy over 50 unseen episodes (unseen-eval-curve.csv).
--reference: curves of reference runs (the DEX code on SurRoL; folders holding the DEX
logger's eval.csv, success over its 20 eval episodes at each evaluation).
--commands: each run's command line (from run.json, the binary named `acssil`, --out left
out) and the revision its binary was built from.
--readme FILE: rewrites, in FILE, the first table under each of the headings "## Commands",
"## Curves (20 episodes)", "## Curves (each evaluated policy over 50 unseen episodes)" and
"## Final success" with the --commands, plain, --unseen and --summary tables of the runs.
"""
import argparse
import json
import csv
import statistics
import sys
import shlex
import tomllib
from pathlib import Path


def curve(run):
    with open(Path(run) / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["kind"] == "eval"]
    return {int(r["step"]): float(r["eval/success_rate"]) for r in rows}


def unseen_curve(run):
    path = Path(run) / "unseen-eval-curve.csv"
    if not path.exists():
        return {}
    with open(path) as f:
        return {int(r["step"]): float(r["unseen_success_rate_50"]) for r in csv.DictReader(f)}


def reference_curve(run):
    with open(Path(run) / "eval.csv") as f:
        return {int(float(r["step"])): float(r["episode_sr"]) for r in csv.DictReader(f)}


def unseen_final(run):
    path = Path(run) / "unseen-eval.json"
    return json.loads(path.read_text())["success_rate"] if path.exists() else None


def setting(run):
    """replay.demos, with "+keep" where replay.keep_demos kept the demo episodes."""
    with open(Path(run) / "config.toml", "rb") as f:
        replay = tomllib.load(f)["replay"]
    return replay["demos"] + ("+keep" if replay.get("keep_demos") else "")


def curves_table(runs, read=curve):
    curves = {run: read(run) for run in runs}
    curves = {run: c for run, c in curves.items() if c}
    steps = sorted({s for c in curves.values() for s in c})
    print("| run | " + " | ".join(f"{s // 1000}K" for s in steps) + " |")
    print("|---|" + "---|" * len(steps))
    for run, c in curves.items():
        name = "/".join(Path(run).parts[-3:])
        print(f"| {name} | " + " | ".join(f"{c[s]:.2f}" if s in c else "" for s in steps) + " |")


def summary_table(runs):
    groups = {}
    for run in runs:
        groups.setdefault(str(Path(run).parent), []).append(run)
    print("| runs | replay.demos | steps | final eval success per seed (20 episodes) | mean | std | 50 unseen episodes per seed | mean | std |")
    print("|---|---|---|---|---|---|---|---|---|")
    for group, members in groups.items():
        settings = {setting(r) for r in members}
        if len(settings) != 1:
            sys.exit(f"{group}: runs of different replay.demos settings {sorted(settings)} are never pooled")
        finals, unseen, steps = [], [], set()
        for r in sorted(members):
            c = curve(r)
            last = max(c)
            steps.add(last)
            finals.append((Path(r).name, c[last]))
            if unseen_final(r) is not None:
                unseen.append((Path(r).name, unseen_final(r)))
        step = "/".join(f"{s // 1000}K" for s in sorted(steps))
        name = "/".join(Path(group).parts[-2:])
        print(f"| {name} | {settings.pop()} | {step} | {seed_cells(finals)} | {seed_cells(unseen)} |")


def commands_table(runs):
    print("| run | command | revision |")
    print("|---|---|---|")
    for run in runs:
        info = json.loads((Path(run) / "run.json").read_text())
        argv = info["command"][1:]
        if "--out" in argv:
            at = argv.index("--out")
            del argv[at:at + 2]
        command = f"`{shlex.join(['acssil', *argv])}`"
        if "keep_demos_from_step" in info:
            command += f" (then `--resume --keep-demos` at {info['keep_demos_from_step'] // 1000}K)"
        name = "/".join(Path(run).parts[-3:])
        print(f"| {name} | {command} | {info['git_revision'][:7]} |")


def seed_cells(named):
    """'s1 0.80, s2 0.70 | mean | std', or blanks where nothing was measured (no std for one
    run: one seed says nothing about the spread, as the report's "—")."""
    if not named:
        return " | | "
    values = [v for _, v in named]
    per_seed = ", ".join(f"{name} {v:.2f}" for name, v in named)
    spread = f"{statistics.pstdev(values):.2f}" if len(values) > 1 else "—"
    return f"{per_seed} | {statistics.mean(values):.2f} | {spread}"


def readme(path, runs):
    """Replaces the table under each known heading of `path` with a fresh one."""
    import contextlib
    import io

    tables = {
        "## Commands": commands_table,
        "## Curves (20 episodes)": curves_table,
        "## Curves (each evaluated policy over 50 unseen episodes)": lambda r: curves_table(r, unseen_curve),
        "## Final success": summary_table,
    }
    lines = Path(path).read_text().split("\n")
    out, i = [], 0
    while i < len(lines):
        out.append(lines[i])
        make = tables.get(lines[i])
        i += 1
        if make is None:
            continue
        while i < len(lines) and not lines[i].startswith("|"):
            out.append(lines[i])
            i += 1
        while i < len(lines) and lines[i].startswith("|"):
            i += 1
        text = io.StringIO()
        with contextlib.redirect_stdout(text):
            make(runs)
        out.extend(text.getvalue().rstrip("\n").split("\n"))
    Path(path).write_text("\n".join(out))


if __name__ == "__main__":
    def run_folder(path):
        if not Path(path).is_dir():
            raise argparse.ArgumentTypeError(f"not a run folder: {path}")
        return path

    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n\n", 2)[2],  # the modes, past the docstring's usage line
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    mode = parser.add_mutually_exclusive_group()
    for flag in ("--summary", "--unseen", "--reference", "--commands"):
        mode.add_argument(flag, action="store_true")
    mode.add_argument("--readme", metavar="FILE")
    parser.add_argument("runs", nargs="+", type=run_folder, metavar="RUN")
    args = parser.parse_args()
    if args.readme:
        readme(args.readme, args.runs)
    elif args.summary:
        summary_table(args.runs)
    elif args.commands:
        commands_table(args.runs)
    elif args.reference:
        curves_table(args.runs, reference_curve)
    elif args.unseen:
        curves_table(args.runs, unseen_curve)
    else:
        curves_table(args.runs)
