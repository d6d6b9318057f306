"""hfojax: Half Field Offense in pure JAX."""
