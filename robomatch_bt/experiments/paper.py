"""The RoboMatch paper's published figures that the experiments put beside ours (PAPER.md, FACTS.md)."""

from __future__ import annotations

TABLE5: dict[str, dict[str, float]] = {
    "transfer_cube": {"dp": 80, "dp_quat": 98, "dp_fe_ema": 94, "pvedp": 100, "act": 86},
    "insertion": {"dp": 36, "dp_quat": 52, "dp_fe_ema": 48, "pvedp": 79, "act": 32},
}
"""Table V: success rate (%) on the simulated short tasks (Task 1 Transfer Cube, Task 2 Insertion)."""

TABLE3: dict[str, dict[str, list[float]]] = {
    "clean_trash": {
        "amn": [74, 70, 54, 50],
        "act_e2e": [54, 46, 26, 10],
        "dp_e2e": [30, 14, 0, 0],
        "pvedp_e2e": [66, 42, 20, 8],
    },
    "deliver_tool": {
        "amn": [100, 68, 66, 62, 48, 44],
        "act_e2e": [100, 52, 34, 24, 6, 2],
        "dp_e2e": [100, 26, 8, 0, 0, 0],
        "pvedp_e2e": [100, 54, 28, 8, 0, 0],
    },
}
"""Table III: success (%) after each stage of the long tasks (Clean Trash: Grasp, Move, Throw, Back;
Deliver Tool: Move, Grasp (screw), Grasp (pouch), Move, Put, Back)."""

DEMOS: dict[str, int] = {"transfer_cube": 100, "insertion": 100, "clean_trash": 50, "deliver_tool": 50}
"""Demonstrations per task in the paper (its Table I): scripted in simulation, teleoperated for the long tasks."""

TRIALS = 50
"""Trials per figure in the paper."""

SOURCE = {
    "table5": "RoboMatch paper, Table V (success rate %, simulated Tasks 1-2; 100 scripted demonstrations, "
    "PVE-DP at 3 cameras 480x640 on a GPU)",
    "table3": "RoboMatch paper, Table III (success after each stage %, 50 trials; 50 real teleoperated "
    "demonstrations of 3000+ steps)",
}
