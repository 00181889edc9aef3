"""The command line of the studies: ``python -m disa_iql.reproduce study=<name>`` runs the spec
of :mod:`disa_iql.study` registered as ``<name>`` (``make reproduce-tables``, ``make
ablate-penalties``, ... call it) and writes ``<results_dir>/<name>/REPORT.md``."""
