"""Reproduction of the paper's Tables I and II, its figures and the penalty ablation.

``python -m disa_iql.reproduce profile=default`` (``make reproduce-tables``): datasets, one Hydra
multirun of the training app over the grid, then ``<results_dir>/REPORT.md`` with tables
(mean and 95% bootstrap CI over seeds, the paper's values beside), LaTeX copies and figures.
``what=ablation`` (``make ablate-penalties``) writes ``ABLATION.md`` instead.
"""
