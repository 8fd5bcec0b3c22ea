"""LQR gains of the rMPC at a dual-tank design-run point, Bryson-scaled and unscaled
(docs/robust-mpc.md). Run: python bench/gains.py"""
import ccd, numpy as np
from ccd.control.rmpc import RobustMPC, RMPCOptions
from ccd.plant import linearize
pr = ccd.problems.get('dual_tank')
p = np.array([5,5,26.967,5.0]); x = np.array([0.37,0.1,49.5,42.4,32.8]); u=np.array([0.0269,0.2588])
for bryson in (True, False):
    mpc = RobustMPC(pr, RMPCOptions(bryson=bryson))
    lin = linearize(mpc.lin, x, u, pr.d_nominal[0], p)
    K, nc = mpc.gain(lin)
    print('bryson' if bryson else 'unscaled', 'K (kg/s per unit of M_f, M_r, T_h, T_c, T_r):'); print(K.round(4))
    print('  |dm_r/dT_h| =', abs(K[1,2]), 'kg/s per K;  |dm_f/dT_h| =', abs(K[0,2]))
