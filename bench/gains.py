"""LQR gains of the rMPC at a dual-tank design-run point, Bryson-scaled and unscaled.

docs/robust-mpc.md quotes these numbers. Run: ``python bench/gains.py``.
"""

import numpy as np

import ccd
from ccd.control.rmpc import RMPCOptions, RobustMPC
from ccd.model.plant import linearize

problem = ccd.problems.get("dual_tank")
p = np.array([5.0, 5.0, 26.967, 5.0])
x = np.array([0.37, 0.1, 49.5, 42.4, 32.8])
u = np.array([0.0269, 0.2588])
for bryson in (True, False):
    mpc = RobustMPC(problem, RMPCOptions(bryson=bryson))
    K = mpc.gain(linearize(mpc.lin, x, u, problem.d_nominal[0], p))[0]
    print("Bryson" if bryson else "unscaled",
          "K ((kg/s) per kg or per K of M_f, M_r, T_h, T_c, T_r):")
    print(K.round(4))
