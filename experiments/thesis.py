"""The thesis's chapter-3 figures (copied from ../shared/thesis/tables.md), printed beside
ours. Percentages."""

# Table 3.2: (P, R, F1) by method and "train v test".
TABLE_3_2 = {
    ("oes", "UK v UK"): (98.6, 96.7, 97.6), ("oes", "UK v Spain"): (98.9, 86.8, 92.5),
    ("oes", "Spain v Spain"): (98.4, 93.8, 96.0), ("oes", "Spain v UK"): (96.4, 88.7, 92.4),
    ("fec", "UK v UK"): (98.4, 97.6, 97.6), ("fec", "UK v Spain"): (91.4, 83.9, 87.5),
    ("fec", "Spain v Spain"): (96.0, 89.6, 92.7), ("fec", "Spain v UK"): (98.1, 91.3, 94.6),
    ("eac", "UK v UK"): (98.4, 92.5, 95.4), ("eac", "UK v Spain"): (96.1, 81.6, 88.3),
    ("eac", "Spain v Spain"): (97.8, 92.1, 94.9), ("eac", "Spain v UK"): (97.4, 86.0, 91.3),
    ("orgs", "UK v UK"): (99.2, 91.7, 95.3), ("orgs", "UK v Spain"): (94.8, 86.1, 90.2),
    ("orgs", "Spain v Spain"): (98.3, 93.4, 95.8), ("orgs", "Spain v UK"): (95.1, 90.1, 92.5),
}

# Table 3.3: [method][test][train] -> AP@0.5 and mAP@[.5:.95].
_SETS = ("uk1", "uk2", "spain")
_AP = {
    "fec": [[98.2, 96.3, 95.5], [97.7, 99.1, 96.6], [90.2, 89.7, 95.9]],
    "eac": [[98.1, 97.0, 95.1], [96.2, 98.1, 96.0], [93.5, 93.2, 97.2]],
    "orgs": [[98.4, 96.7, 95.4], [95.6, 98.1, 95.3], [93.9, 94.1, 98.0]],
    "oes": [[99.3, 97.6, 94.9], [97.4, 99.0, 95.3], [93.9, 94.2, 97.2]],
}
_MAP = {
    "fec": [[96.1, 92.2, 94.3], [92.4, 92.1, 93.1], [56.3, 61.3, 65.2]],
    "eac": [[96.9, 94.3, 95.1], [93.1, 92.6, 93.5], [68.2, 73.1, 74.6]],
    "orgs": [[95.8, 95.0, 95.7], [93.3, 92.9, 93.4], [67.3, 74.7, 75.1]],
    "oes": [[97.1, 95.1, 96.1], [94.5, 93.1, 93.9], [71.4, 75.2, 76.3]],
}
TABLE_3_3_AP = {(m, te, tr): _AP[m][i][j] for m in _AP for i, te in enumerate(_SETS)
                for j, tr in enumerate(_SETS)}
TABLE_3_3_MAP = {(m, te, tr): _MAP[m][i][j] for m in _MAP for i, te in enumerate(_SETS)
                 for j, tr in enumerate(_SETS)}

# §3.2.2.3: frames per second on an Intel i7 at 3.7 GHz (512x424).
FPS = {"fec": 9.39, "eac": 10.99, "orgs": 10.38, "oes": 14.56}

# Tables 4.1 (instance mAP) and 4.2 (semantic mIoU): [method][test][train].
_T41 = {"oes": [[97.1, 95.1, 96.1], [94.5, 93.1, 93.9], [71.4, 75.2, 76.3]],
        "cnn": [[94.8, 93.3, 76.3], [91.3, 93.1, 76.4], [79.1, 81.2, 87.4]]}
_T42 = {"cnn": [[95.1, 93.9, 85.2], [92.4, 94.2, 85.4], [81.3, 85.1, 94.3]],
        "oes": [[95.1, 93.1, 90.7], [92.1, 92.9, 93.1], [69.3, 72.7, 75.7]]}
TABLE_4_1 = {(m, te, tr): _T41[m][i][j] for m in _T41 for i, te in enumerate(_SETS)
             for j, tr in enumerate(_SETS)}
TABLE_4_2 = {(m, te, tr): _T42[m][i][j] for m in _T42 for i, te in enumerate(_SETS)
             for j, tr in enumerate(_SETS)}
