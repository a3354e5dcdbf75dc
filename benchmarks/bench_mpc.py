"""LMPC step (condensed QP + DAQP) against CasADi + IPOPT on identical problems (see ecocruise.evaluation).

Run ``python benchmarks/bench_mpc.py [--steps N] [--no-ipopt]``; prints JSON.
"""

from __future__ import annotations

import argparse
import json

from ecocruise.evaluation import main
from ecocruise.model import FORD_ESCAPE_2015

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--no-ipopt", action="store_true", help="skip the CasADi + IPOPT comparison")
    args = parser.parse_args()
    print(json.dumps(main(args.steps, ipopt=not args.no_ipopt, params=FORD_ESCAPE_2015), indent=2))
