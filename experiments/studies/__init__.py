"""Studies on the model: what-if, run time against error, numerical stability, machine-check."""
