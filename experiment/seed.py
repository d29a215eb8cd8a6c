"""The seed paper's published figures that the experiment compares with (for the seed's arm only)."""
from __future__ import annotations

# Sec. 5, Tab. 1 of the seed paper: RMSE of the joint angles [rad] and speeds [rad/s] of its design.
SEED_TAB1 = {"rmse_q": [4.6657e-4, 4.8859e-4], "rmse_dq": [0.0176, 0.0361],
             "source": "seed paper, Sec. 5, Tab. 1 (Root Mean Square Errors)"}
