"""Wall time of ``ecocruise reproduce``: cold (an empty cache: the networks are trained) and warm (reused).

Run ``python benchmarks/bench_reproduce.py [--full] [--repeat N]``; prints one JSON object. Each run is the
installed ``ecocruise`` command in a subprocess with ``ECOCRUISE_CACHE`` pointing at a fresh temporary folder
(cold) or at the one the cold run filled (warm), so nothing of the user's cache is read or changed.

The seconds depend on the machine (its cores and what else runs on it: the load average is reported); the
ratio ``warm_over_cold`` and the stage shares (network, grid, figures) from each run's own ``timings_s`` do
much less, and are what to compare across machines. ``--full`` adds the full run (about 10 minutes cold on two
cores), ``--repeat`` the number of warm runs whose median is reported. Both time the paper's vehicle
(``--vehicle paper-escape``), so that the figures compare with earlier ones.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _run(args: list[str], cache: Path, out: Path) -> dict[str, object]:
    env = dict(os.environ, ECOCRUISE_CACHE=str(cache))
    t0 = time.perf_counter()
    proc = subprocess.run(["ecocruise", "reproduce", *args, "--out", str(out), "--json"], env=env,
                          capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"bench_reproduce: 'ecocruise reproduce {' '.join(args)}' failed ({proc.returncode}): "
                         f"{proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ''}")
    timings = json.loads(proc.stdout)["timings_s"]
    return {"wall_s": wall, "network_s": timings.get("network_s"), "grid_s": timings.get("grid_s"),
            "figures_s": timings.get("figures_s"), "total_s": timings.get("total_s")}


def bench(mode: str, repeat: int) -> dict[str, object]:
    """Cold then ``repeat`` warm runs of ``reproduce`` in ``mode`` ("quick" or "full")."""
    # The paper's vehicle only: a full run without --vehicle runs every built-in vehicle (about twice as long).
    flags = (["--quick"] if mode == "quick" else []) + ["--vehicle", "paper-escape"]
    with tempfile.TemporaryDirectory(prefix="ecocruise-bench-") as tmp:
        root = Path(tmp)
        cold = _run(flags, root / "cache", root / "cold")
        warm = [_run(flags, root / "cache", root / f"warm{i}") for i in range(repeat)]
    warm_wall = float(np.median([w["wall_s"] for w in warm]))
    return {f"{mode}_cold_s": cold["wall_s"], f"{mode}_cold_stages_s": cold,
            f"{mode}_warm_s_median": warm_wall, f"{mode}_warm_runs": len(warm),
            f"{mode}_warm_over_cold": warm_wall / float(cold["wall_s"])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="also time the full run (cold and warm)")
    parser.add_argument("--repeat", type=int, default=1, help="warm runs per mode (median reported)")
    args = parser.parse_args()
    if args.repeat < 1:
        raise SystemExit("bench_reproduce: --repeat must be >= 1")
    out: dict[str, object] = {"cpu_count": os.cpu_count(), "load_average_start": list(os.getloadavg()),
                              "python": sys.version.split()[0]}
    out.update(bench("quick", args.repeat))
    if args.full:
        out.update(bench("full", args.repeat))
    out["load_average_end"] = list(os.getloadavg())
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
