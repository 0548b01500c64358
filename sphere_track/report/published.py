"""The paper's published indicators, transcribed once from its Tables I and II.

Source: Y. Liu, T. Hu, X. Guan, Y. Wang, B. Zhang, Y. Wang, G. Li, "Adaptive Model Prediction
Control-Based Multi-Terrain Trajectory Tracking Framework for Mobile Spherical Robots",
Section IV, Table I ("Trajectory Tracking on Flat Tiled Floor") and Table II ("Trajectory
Tracking on Multiple Terrains").  Values are copied digit for digit (e.g. 0.859049 stays as
printed).

Three kinds of cell are kept apart on purpose:
- a number: the paper's value;
- ``None``: the paper prints "None" (the quantity does not exist for that run);
- absent key: the paper does not report the indicator (Table II has no t_re, e_rmser; the varied
  terrain has no table at all).
"""

from __future__ import annotations

import csv
import io

# table, terrain, trajectory, uncertainty, planner, then the eight indicators of Section IV.A.
# "None" = the paper's None; "" = not reported.
_TABLES = """\
table,terrain,trajectory,uncertainty,planner,t_r,d_m,d_mr,d_fp,e_rmsv,e_rmsq,t_re,e_rmser
I,flat,sine,none,mpc,6.5,0.1515,0.0645,0.8614,None,None,None,None
I,flat,sine,none,anmpc_small,5.9,0.1186,0.0548,0.7055,0.0061,9.10E-5,None,None
I,flat,sine,none,anmpc_large,6.5,0.1179,0.0555,0.6671,0.0240,1.02E-4,None,None
I,flat,sine,none,vanmpc,4.9,0.1154,0.0640,0.6699,0.0048,5.67E-5,None,None
I,flat,sine,dv02,mpc,None,0.8425,None,1.113,None,None,None,None
I,flat,sine,dv02,anmpc_small,9.5,0.2215,0.0914,1.024,0.0070,8.66E-5,15.1,0.3638
I,flat,sine,dv02,anmpc_large,10.7,0.2228,0.1107,0.9430,0.0275,1.90E-4,3.3,0.4749
I,flat,sine,dv02,vanmpc,7.2,0.1825,0.0932,0.9043,0.0118,6.53E-5,1.3,0.2166
I,flat,sine,dv04,mpc,None,2.8338,None,1.553,None,None,None,None
I,flat,sine,dv04,anmpc_small,35.4,0.859049,0.1461,1.39,0.0191,4.05E-4,31.7,0.4119
I,flat,sine,dv04,anmpc_large,16.1,0.5986,0.5234,1.247,0.0488,7.24E-4,7.9,0.2738
I,flat,sine,dv04,vanmpc,19.9,0.4474,0.1533,1.206,0.0271,1.50E-4,6.8,0.2489
II,rubber,sine,none,mpc,8.9,0.2093,0.1092,0.8293,None,None,,
II,rubber,sine,none,anmpc_small,8.0,0.1783,0.0941,0.7686,0.0073,3.88E-4,,
II,rubber,sine,none,anmpc_large,6.3,0.1985,0.1424,0.7137,0.0362,7.28E-4,,
II,rubber,sine,none,vanmpc,5.6,0.1228,0.0662,0.6864,0.0067,1.20E-4,,
II,hollow_tiles,sine,none,mpc,None,0.9210,None,1.3490,None,None,,
II,hollow_tiles,sine,none,anmpc_small,19.3,0.4615,0.2053,1.1830,0.0110,6.09E-4,,
II,hollow_tiles,sine,none,anmpc_large,22.4,0.4767,0.1425,1.0990,0.0410,7.33E-4,,
II,hollow_tiles,sine,none,vanmpc,7.1,0.1794,0.1025,0.7726,0.0081,2.70E-4,,
II,grass,sine,none,mpc,None,1.3654,None,1.278,None,None,,
II,grass,sine,none,anmpc_small,28.4,0.4981,0.1028,0.9352,0.0118,0.0014,,
II,grass,sine,none,anmpc_large,21.7,0.4605,0.2251,0.7998,0.0755,0.0020,,
II,grass,sine,none,vanmpc,10.0,0.2701,0.2151,0.7245,0.0273,0.0013,,
"""

Condition = tuple[str, str, str]  # (terrain, trajectory, uncertainty)


def _cell(text: str) -> float | None:
    return None if text == "None" else float(text)


def _load() -> dict[tuple[str, str, str, str], dict[str, float | None]]:
    out: dict[tuple[str, str, str, str], dict[str, float | None]] = {}
    for row in csv.DictReader(io.StringIO(_TABLES)):
        key = (row.pop("terrain"), row.pop("trajectory"), row.pop("uncertainty"), row.pop("planner"))
        row.pop("table")
        out[key] = {k: _cell(v) for k, v in row.items() if v != ""}
    return out


def _load_printed() -> dict[tuple[str, str, str, str], dict[str, str]]:
    out: dict[tuple[str, str, str, str], dict[str, str]] = {}
    for row in csv.DictReader(io.StringIO(_TABLES)):
        key = (row.pop("terrain"), row.pop("trajectory"), row.pop("uncertainty"), row.pop("planner"))
        row.pop("table")
        out[key] = {k: v for k, v in row.items() if v != ""}
    return out


PUBLISHED = _load()
PRINTED = _load_printed()  # the same cells as the paper prints them: 1.113, 6.5, 9.10E-5


def published(condition: Condition, planner: str) -> dict[str, float | None]:
    """The paper's indicators for this condition and planner; keys absent where not reported."""
    return dict(PUBLISHED.get((*condition, planner), {}))


def printed(condition: Condition, planner: str) -> dict[str, str]:
    """``published``'s cells as the paper prints them, digit for digit (a table that shows the
    published value beside ours shows it so: reformatted, 1.113 read 1.1130 and 6.5 read 6.50,
    digits the paper never gave)."""
    return dict(PRINTED.get((*condition, planner), {}))
