"""``python -m studies.NAME --out DIR [--quick]`` for any study module."""

import argparse
import json
from pathlib import Path


def run_module(main, argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--out", default="out")
    p.add_argument("--quick", action="store_true")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res = main(out, quick=a.quick)
    print(json.dumps({k: v for k, v in res.items() if k != "metrics"}, indent=2, default=float))
