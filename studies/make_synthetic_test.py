"""Regenerate the SYNTHETIC example test data of assets/testdata/ (not a measurement).

    python studies/make_synthetic_test.py [RUN_DIR] [--out assets/testdata] [--overlay]

RUN_DIR is a saved run of titan4-flight (default: run it into studies/out/synthetic_test). The
pressure traces get a 0.3 ms shift, a 10 % gain error, 1 % noise and 15 % ringing at 18 kHz
(plfsep_mb/studies/synthetic_test.py); with --overlay the README's picture is remade too
(`plfsep compare` with a 5 kHz order-4 low-pass, its overlay copied to assets/testdata/).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from _common import out_dir, run_into

from plfsep_mb.outputs.compare import OVERLAY_FILE, compare
from plfsep_mb.studies.synthetic_test import make_synthetic_test

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", nargs="?")
    ap.add_argument("--out", default=str(REPO / "assets" / "testdata"))
    ap.add_argument("--overlay", action="store_true")
    args = ap.parse_args(argv)
    if args.run_dir:
        run = Path(args.run_dir)
    else:
        folder = out_dir("synthetic_test", None)
        run_into(folder, "titan4-flight")
        run = folder / "titan4-flight"
    toml = make_synthetic_test(run, args.out)
    print(f"wrote {toml} and {toml.with_suffix('.csv')}")
    if args.overlay:
        work = out_dir("synthetic_test_compare", None)
        compare(run, toml, work, cutoff_hz=5000.0, order=4)
        shutil.copyfile(work / OVERLAY_FILE, Path(args.out) / f"{toml.stem}-overlay.png")
        print(f"wrote {Path(args.out) / (toml.stem + '-overlay.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
