"""The first honest SIME result: one round on a Meta-World task and on robosuite Lift.

Runs `sime improve` for each config in benchmarks/configs/first_result_*.json into
runs/<name>/ (checkpoints and episode files stay there), then copies results.json,
report.json and the plots to benchmarks/results/<name>/.

    python benchmarks/first_result.py                 # all first_result configs
    python benchmarks/first_result.py push_wall       # one of them
"""

import argparse
import shutil
from pathlib import Path

from sime.config import ImproveConfig
from sime.loop import run_improve
from sime.report import result_table, write_report

HERE = Path(__file__).parent


def main(names: list[str]) -> None:
    configs = sorted((HERE / "configs").glob("first_result_*.json"))
    for path in configs:
        name = path.stem.removeprefix("first_result_")
        if names and name not in names:
            continue
        run = Path("runs") / f"first_result_{name}"
        results = run_improve(ImproveConfig.from_file(path), run)
        table = write_report(run)
        dest = HERE / "results" / f"first_result_{name}"
        dest.mkdir(parents=True, exist_ok=True)
        for artifact in (
            "config.json",
            "results.json",
            "report.json",
            "success_by_round.png",
            "diversity.png",
            "trajectories.png",
        ):
            if (run / artifact).exists():
                shutil.copy(run / artifact, dest / artifact)
        (dest / "table.txt").write_text(table + "\n")
        print(result_table(results), flush=True)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", help="configs to run, e.g. lift (default: all)")
    main(parser.parse_args().names)
