"""The design stages: estimator bank, minimal gains, LMI, sliding mode, hardening, and their composition."""
