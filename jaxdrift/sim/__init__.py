"""Closed-loop simulation: the loop step (loop.py), its lap rules (rules.py), the batch
driver (driver.py), its Dataset (results.py, metrics.py) and the offline drift detector."""
