"""Stage: viscosity estimation by backpropagation (lfcc estimate)."""
