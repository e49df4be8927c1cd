"""Optuna studies of `vtp fit` runs (`vtp sweep`) and the paper's tables from them (`vtp report`).

definition.py (the sweep file, checked), storage.py (where the study lives), trial.py (one trial: its fit
command, objective and records), run.py (the study loop, `vtp sweep`), summary.py (trials -> statistics),
findings.py (the paper's numbers and claims, verdicts), report.py (Fig. 8A, Table 1, report.md: `vtp report`).
"""
