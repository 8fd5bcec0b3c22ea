"""NOMAD's own time per evaluation, on a blackbox that costs nothing (prints JSON).

Rerun: ``python bench/nomad_overhead.py`` or ``python bench/run.py --only nomad_overhead``.

rCCD's outer search runs in the main process while the workers evaluate, so what NOMAD spends
per point is paid once per evaluation, serially. The blackbox here is a quadratic with one
constraint in 11 variables (the dual tank's decision vector), so the time is NOMAD's alone,
with ccd's parameters and with NOMAD's defaults for the two that cost the most: the order of
the evaluation queue (EVAL_QUEUE_SORT) and the poll directions (DIRECTION_TYPE).
"""

from __future__ import annotations

import json
import time

import numpy as np

N_VARS, BUDGET = 11, 300
VARIANTS = {  # on top of ccd's parameters (ccd.search.nomad: NOMAD's defaults for these)
    "ccd": [],
    "queue_sort_dir_last_success": ["EVAL_QUEUE_SORT DIR_LAST_SUCCESS"],
    "ortho_2n_directions": ["DIRECTION_TYPE ORTHO 2N"],
    "both": ["EVAL_QUEUE_SORT DIR_LAST_SUCCESS", "DIRECTION_TYPE ORTHO 2N"],
}


def blackbox(block) -> list[bool]:
    for i in range(block.size()):
        x = block.get_x(i)
        v = np.array([x.get_coord(j) for j in range(x.size())])
        f, h = float(np.sum((v - 0.3) ** 2)), float(max(0.0, 0.5 - v[0]))
        x.setBBO(f"{f!r} {h!r}".encode())
    return [True] * block.size()


def main() -> dict:
    import PyNomad
    base = [f"DIMENSION {N_VARS}", "BB_OUTPUT_TYPE OBJ PB", f"MAX_BB_EVAL {BUDGET}",
            "BB_MAX_BLOCK_SIZE 8", "SEED 0", "DISPLAY_DEGREE 0", "QUAD_MODEL_SEARCH false",
            "INITIAL_FRAME_SIZE ( " + " ".join(["0.05"] * N_VARS) + " )",
            "MIN_FRAME_SIZE ( " + " ".join(["1e-4"] * N_VARS) + " )"]
    out = {}
    for name, extra in VARIANTS.items():
        PyNomad.resetRandomNumberGenerator()
        t0 = time.perf_counter()
        res = PyNomad.optimize(blackbox, [0.6] * N_VARS, [0.0] * N_VARS, [1.0] * N_VARS,
                               base + extra)
        seconds = time.perf_counter() - t0
        out[name] = {"ms_per_evaluation": seconds / res["nb_evals"] * 1e3,
                     "evaluations": res["nb_evals"]}
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
