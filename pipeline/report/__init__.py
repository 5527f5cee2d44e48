"""`lfcc report`: Tables 1 and 2 from the evaluated runs, and what accuracy costs in time."""
