"""Vehicle physics: the roll-plane and single-track models and the load transfer ratio; no solver."""
