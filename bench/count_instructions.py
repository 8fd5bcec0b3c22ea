"""Instructions per inner evaluation, counted by valgrind (noise-free; prints JSON).

Rerun: ``python bench/count_instructions.py`` (needs ``valgrind``; about a minute).

Wall-clock figures on a shared machine move by tens of percent; valgrind's instruction count
does not (the same binary and inputs give the same count whatever else runs). Each tube is run
twice under ``valgrind --tool=callgrind``: one process builds the evaluator and evaluates once
(compiling and warming up), the other does the same and then evaluates ``N`` more times; the
difference over N is the count of one evaluation. Instructions are not time (a BLAS kernel
retires more per nanosecond than the Python interpreter), but a change that removes work shows
here first.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
N = 4
SCRIPT = """
import sys, numpy as np
sys.path.insert(0, {root!r})
import ccd
from ccd.methods.evaluation import Evaluator
from ccd.methods.rccd import RCCDOptions
pr = ccd.problems.get("dual_tank")
z = np.array([5.0, 5.0, 26.967, 5.0, 0.60, 0.30, 47.5, 30.0, 28.0, 0.005, 0.1])
ev = Evaluator(pr, RCCDOptions.of(tube=sys.argv[1]))
ev.evaluate(z)
for _ in range(int(sys.argv[2])):
    ev.evaluate(z)
"""


def count(script: Path, tube: str, n: int) -> int:
    out = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null",
                          sys.executable, str(script), tube, str(n)],
                         capture_output=True, text=True, check=True).stderr
    return int(re.search(r"Collected : (\d+)", out).group(1))


def main() -> dict:
    if shutil.which("valgrind") is None:
        return {"error": "valgrind not found"}
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "evaluate.py"
        script.write_text(SCRIPT.format(root=str(ROOT)))
        out = {}
        for tube in ("horizon", "mission"):
            base, more = count(script, tube, 0), count(script, tube, N)
            out[f"inner_eval_{tube}_instructions"] = (more - base) // N
    out["mission_over_horizon_instructions"] = (out["inner_eval_mission_instructions"]
                                                / out["inner_eval_horizon_instructions"])
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
