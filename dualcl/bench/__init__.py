"""Speed benchmarks (``dualcl bench ...``)."""
