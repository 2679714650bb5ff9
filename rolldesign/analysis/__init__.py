"""After the design, never before it: simulate, verify and its adversary, report, plots."""
