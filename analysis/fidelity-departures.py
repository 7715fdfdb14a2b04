"""The measured departure table: fidelity.md's ranked departures, each with the recorded
sequence that shows it and the numbers of both simulators there, read from a report of
`acssil fidelity --json` (default: the committed baseline). Given two reports (two scene
versions, say), every cell reads "first → second".

    python3 analysis/fidelity-departures.py [results/reference/fidelity/baseline-v4.json [baseline-v5.json]]
"""

import json
import sys

TASKS = ["needle-pick", "gauze-retrieve", "peg-transfer", "needle-regrasp"]
SHORT = {"needle-pick": "NP", "gauze-retrieve": "GR", "peg-transfer": "PT", "needle-regrasp": "NR"}

# (departure, kinds that show it, what is read, a function of one kind's summary -> text)
DEPARTURES = [
    ("1. The tool passes through what is not dynamic (the supports)",
     ["probe-press"],
     "tool-tip error median / p95 / at step 50 (mm); jaw error p95 (rad)",
     lambda k: f"{k['tip_mm_median']:.1f} / {k['tip_mm_p95']:.1f} / {k['tip_mm_final_median']:.1f}; {k['jaw_rad_p95']:.2f}"),
    ("1. The tool passes through what is not dynamic (PSM2 driven through the needle PSM1 holds)",
     ["probe-collide"],
     "object travel SurRoL / ours (mm, median); object error median / p95 (mm); weld events agree",
     lambda k: f"{k['surrol_travel_mm_median']:.1f} / {k['ours_travel_mm_median']:.1f}; {k['object_mm_median']:.1f} / {k['object_mm_p95']:.1f}; {k['events_agree']:.2f}"),
    ("2. Closing pushes the object (independent finger servos)",
     ["probe-offcentre"],
     "grasped SurRoL / ours; success SurRoL / ours; outcome agreement",
     lambda k: f"{k['surrol_grasped']:.2f} / {k['ours_grasped']:.2f}; {k['surrol_success']:.2f} / {k['ours_success']:.2f}; {k['outcome_agree']:.2f}"),
    ("3. The motion inside a step (SurRoL's fast servo; our fingers can step over the wire)",
     ["probe-push", "probe-carry"],
     "object travel SurRoL / ours (mm, median); object error p95 (mm)",
     lambda k: f"{k['surrol_travel_mm_median']:.1f} / {k['ours_travel_mm_median']:.1f}; {k['object_mm_p95']:.1f}"),
    ("4. The grasp rule (friction lift before the weld, release on lost contact)",
     ["oracle-0", "probe-carry", "probe-handover-lead0", "probe-handover-lead4"],
     "weld events agree within ±1 step; grasped SurRoL / ours",
     lambda k: f"{k['events_agree']:.2f}; {k['surrol_grasped']:.2f} / {k['ours_grasped']:.2f}"),
    ("5. Finger geometry and the jaw reading",
     ["oracle-0"],
     "jaw error at step 50, closed on the object (rad)",
     lambda k: f"{k['jaw_rad_final_median']:.3f}"),
    ("6-8. Collision shapes, the drop and settle at reset",
     ["oracle-0"],
     "object error right after reset (mm, median)",
     lambda k: f"{k['object_mm_reset_median']:.2f}"),
    ("7. IK tracking (SurRoL moves 0.0496 of a commanded 0.05)",
     ["oracle-0.1", "random"],
     "tool-tip error median / at step 50 (mm), no contact",
     lambda k: f"{k['tip_mm_median']:.2f} / {k['tip_mm_final_median']:.2f}"),
]


def main(paths):
    reports = [json.load(open(p)) for p in paths]
    kinds = [{(k["task"], k["kind"]): k for k in r["kinds"]} for r in reports]
    versions = " → ".join(str(r["scene_version"]) for r in reports)
    print(f"Scene version {versions}; from {', '.join(paths)}\n")

    def cells(seq, text):
        out = []
        for t in TASKS:
            got = [text(k[(t, seq)]) if (t, seq) in k else "—" for k in kinds]
            out.append(" → ".join(got) if got[0] != "—" else "—")
        return out

    print("| departure | sequence | read | " + " | ".join(SHORT[t] for t in TASKS) + " |")
    print("|---|---|---|" + "---|" * len(TASKS))
    for name, seqs, what, cell in DEPARTURES:
        for seq in seqs:
            row = cells(seq, cell)
            if all(c == "—" for c in row):
                continue
            print(f"| {name} | {seq} | {what} | " + " | ".join(row) + " |")
    print("\nOutcome agreement (same final success in both) and success SurRoL / ours, per kind:\n")
    # One run's checkpoints are in transfer.json's rank agreement, not here.
    order = sorted({k for _, k in kinds[0] if "-step" not in k}, key=lambda s: (not s.startswith("oracle"), s))
    print("| kind | " + " | ".join(SHORT[t] for t in TASKS) + " |")
    print("|---|" + "---|" * len(TASKS))
    for seq in order:
        row = cells(seq, lambda k: f"{k['outcome_agree']:.2f} ({k['surrol_success']:.2f} / {k['ours_success']:.2f})")
        print(f"| {seq} | " + " | ".join(row) + " |")


if __name__ == "__main__":
    main(sys.argv[1:] or ["results/reference/fidelity/baseline-v4.json"])
