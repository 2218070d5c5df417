"""The benchmark of tlearn (``scripts/bench``): not installed with the packages."""
