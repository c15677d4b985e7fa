"""Numbers printed in the paper (``shared/reference/paper.txt``), kept in one
place so that tables, docs and tests quote the same values."""

from __future__ import annotations

import math

import numpy as np

X0_WORST_CASE = np.array([math.pi / 2, 0, 0, 0, math.pi / 2, 0, 0, 0])

A_APPENDIX = np.array([
    [0, 1, 0, 0, 0, 0, 0, 0],
    [-250, -328.12, 750, 984.38, 250, 325, -750, -975],
    [0, 0, 0, 1, 0, 0, 0, 0],
    [750, 984.37, -2500, -3281.3, -750, -975, 2500, 3250],
    [0, 0, 0, 0, 0, 1, 0, 0],
    [4e5, 5.2e5, 0, 0, -4e5, -5.2e5, 0, 0],
    [0, 0, 0, 0, 0, 0, 0, 1],
    [0, 0, 4e5, 5.2e5, 0, 0, -4e5, -5.2e5],
])
B_APPENDIX = np.zeros((8, 2))
B_APPENDIX[5, 0] = B_APPENDIX[7, 1] = 800.0

K_LQR = np.array([
    [618.16, 146.96, -3.1828, 38.051, 0.54678, 0.097415, -0.18383, -0.03772],
    [106.62, 39.694, 192.96, 17.256, 0.025543, -0.007544, 0.28842, 0.048803],
])
K_I = np.array([[974.53, -225.28], [100.3, 435.82]])
#: K_I(1,2) as printed; the design gives -224.28 (a one-digit typo, MODEL.md)
K_I_TYPO_INDEX = (0, 1)
#: the augmented gain [K_LQR | K_I] (2 x 10) the firmware applies (copy it before changing it)
K_AUG = np.hstack([K_LQR, K_I])

Q_PRINTED = np.diag([1e3, 1, 1e3, 1, 1e3, 1, 1e3, 1, 1e4, 1e4])
#: the Q that reproduces the printed gains: motor positions weighted 10, not 1e3
Q_MODEL = np.diag([1e3, 1, 1e3, 1, 10, 1, 10, 1, 1e4, 1e4])
R = np.diag([0.01, 0.05])

TABLE5_POLES = np.array([
    -0.76922, -0.76924, -2.3476 + 3.0021j, -2.3476 - 3.0021j, -2.73, -3.2036, -17.8, -49.103,
    -5.2011e5, -5.2358e5,
])

#: Table 1: (operating point [th1, th2], (GM dB, PM deg) link 1, (GM dB, PM deg) link 2, verdict)
TABLE1 = (
    ((0.0, 0.0), (150.32, math.inf), (131.08, math.inf), "stable"),
    ((math.pi / 4, math.pi / 4), (39.86, math.inf), (27.70, math.inf), "stable"),
    ((0.0, math.pi / 2), (42.08, math.inf), (36.80, 89.03), "stable"),
    ((math.pi / 2, 0.0), (150.32, 65.95), (-17.48, 87.70), "unstable / worst case"),
    ((math.pi / 2, math.pi / 2), (39.02, -87.27), (130.52, 94.73), "unstable"),
)

ELEMENTS = ("link1", "link2", "motor1", "motor2")
TABLE2 = {  # "RMSE" without vibration; per MODEL.md the final absolute error at 20 s
    "lqr": dict(link1=0.299984, link2=0.066242, motor1=0.070402, motor2=0.023273),
    "lqr_ki": dict(link1=0.000000, link2=0.000000, motor1=0.363295, motor2=0.069296),
}
TABLE3 = {  # "RMSE" with vibration
    "lqr": dict(link1=0.342556, link2=0.104594, motor1=0.193504, motor2=0.086688),
    "lqr_ki": dict(link1=0.106650, link2=0.036836, motor1=0.338017, motor2=0.063467),
}
TABLE4 = {  # energy, "unit torque"
    "rigid": dict(motor1=192.06, motor2=49.52, total=241.58),
    "flexible": dict(motor1=180.89, motor2=38.07, total=218.96),
    "saving_percent": dict(motor1=5.81, motor2=23.12, total=9.36),
}


def paper_table(fmt: str, period_s: float):
    """The paper's appendix gains as the firmware of ``fmt`` takes them: the
    float array :data:`K_AUG` for float64, else a gain table quantized to
    ``fmt`` at ``period_s``."""
    if fmt == "float64":
        return K_AUG
    from firmware_model import gains as G

    return G.quantize(K_AUG, fmt, period_s)


def firmware_gains(table, fmt: str, period_s: float):
    """What a back-end of ``fmt`` takes: ``table`` converted to the format, or
    (None) the paper's gains (:func:`paper_table`)."""
    if table is None:
        return paper_table(fmt, period_s)
    from firmware_model import gains as G

    return G.convert(table, fmt)
