"""The paper's Tables I and II (docs/design.md section 9; 500 test goals each). Column labels
are the algorithms' own (``AlgorithmSpec.label``)."""

from __future__ import annotations

#: the table rows: metric key of ``evaluate_policy``, label, scale for display, decimals
METRICS = (
    ("success_rate", "success rate (%)", 100.0, 1),
    ("average_return", "average reward", 1.0, 1),
    ("average_steps", "average steps", 1.0, 0),
)
TABLE_TITLES = {
    "in_dist": "Table I: in-distribution (full-annulus data, full-annulus goals)",
    "ood": "Table II: out-of-distribution (left-half data, full-annulus goals)",
}
#: PAPER[task][algo][metric], in display units (success rate in %)
PAPER = {
    "in_dist": {
        "bc": {"success_rate": 99.2, "average_return": 42.3, "average_steps": 36},
        "cql": {"success_rate": 65.8, "average_return": 3.7, "average_steps": 91},
        "iql": {"success_rate": 93.3, "average_return": 34.0, "average_steps": 50},
        "disa_iql": {"success_rate": 100.0, "average_return": 42.5, "average_steps": 37},
    },
    "ood": {
        "bc": {"success_rate": 58.8, "average_return": 6.5, "average_steps": 86},
        "cql": {"success_rate": 33.2, "average_return": -22.5, "average_steps": 118},
        "iql": {"success_rate": 75.8, "average_return": 17.1, "average_steps": 76},
        "disa_iql": {"success_rate": 91.2, "average_return": 27.9, "average_steps": 59},
    },
}
