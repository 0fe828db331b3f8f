"""Table 1 of the paper: separation rates of the three-strand (flight) and two-strand (force-margin)
AEDC tests — test data (three-strand only: the two-strand column is held out), this model, and the
paper's own prediction.

    python studies/table1.py [--out DIR]

Writes table1.md, table1.png and the two runs into DIR (default studies/out/table1).
"""

from __future__ import annotations

import argparse
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from _common import markdown_table, out_dir, run_into, save_figure  # noqa: E402

TEST = {"titan4-flight": (5.64, 19.00), "titan4-force-margin": (None, None)}       # paper Table 1
PAPER = {"titan4-flight": (5.49, 18.30), "titan4-force-margin": (None, None)}      # held out in this copy


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    folder = out_dir("table1", args.out)
    model = {}
    for case in TEST:
        s = run_into(folder, case, free_flight=False)
        model[case] = (s["mean"]["cg_velocity_m_s"], s["mean"]["pitch_rate_deg_s"], s["strands"])
    fmt = lambda x, d: "—" if x is None else f"{x:.{d}f}"
    rows = []
    for i, (label, d) in enumerate((("C.G. velocity, m/s", 2), ("Pitch rate, deg/s", 2))):
        row = [label]
        for case in TEST:
            row += [fmt(TEST[case][i], d), fmt(model[case][i], d), fmt(PAPER[case][i], d)]
        rows.append(row)
    header = ["Rate", "3-strand test", "3-strand this model", "3-strand paper",
              "2-strand test", "2-strand this model (blind)", "2-strand paper"]
    text = ("# Table 1 — comparison of fairing separation rates\n\n"
            "Three-strand = `titan4-flight` (calibrated on the test column), two-strand = `titan4-force-margin`\n"
            "(the same case with 2 strands: a blind prediction). The two-strand test and paper columns are\n"
            "held out in the copy of the paper used here; fill in the test value when you have it.\n\n"
            + markdown_table(header, rows))
    (folder / "table1.md").write_text(text)
    print(text)

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, i, unit in ((axes[0], 0, "c.g. velocity (m/s)"), (axes[1], 1, "pitch rate (deg/s)")):
        for k, case in enumerate(TEST):
            vals = [TEST[case][i], model[case][i], PAPER[case][i]]
            for j, (v, lab, col) in enumerate(zip(vals, ("test", "this model", "paper"), ("k", "C0", "C1"))):
                if v is not None:
                    ax.bar(k * 4 + j, v, color=col, label=lab if k == 0 else None)
                    ax.text(k * 4 + j, v, f"{v:.2f}", ha="center", va="bottom", fontsize=8)
        ax.set_xticks([1, 5], ["3 strands", "2 strands\n(blind)"])
        ax.set_ylabel(unit)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    save_figure(fig, folder / "table1.png", "Table 1: separation rates, AEDC tests vs model")
    print(f"wrote {folder / 'table1.md'} and {folder / 'table1.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
